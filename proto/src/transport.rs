//! Async transport over an [`Endpoint`] that moves whole, validated MAVLink
//! frames: UDP (in and out), TCP (in and out) and serial lines.
//!
//! Receiving goes through [`FrameParser`], so garbage and bad checksums are
//! counted and skipped. Sending is synchronous and never blocks on the peer
//! (UDP writes the datagram; TCP and serial hand the bytes to a writer whose
//! queue holds at most [`WRITER_QUEUE_FRAMES`] frames, dropping and counting
//! the rest), so a [`TransportSender`] can be used from a timing thread
//! outside the runtime.
//!
//! A `udpout` is bound to loopback when its peer is there, and takes datagrams from that
//! peer only: a stranger's are dropped unread and counted ([`TransportStats::foreign`]).
//!
//! A transport does not route. `udpout`, `tcpout` and serial have one fixed
//! peer; on `udpin` and `tcpin` the caller says which peers get each frame
//! ([`Dest`]), usually from a [`PeerTable`](crate::route::PeerTable) it
//! learns from the source addresses [`Transport::recv`] reports, after
//! whatever checks it makes, so that a forged frame cannot redirect traffic.

use std::collections::{HashMap, VecDeque};
use std::io::{self, Read, Write};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::mpsc;

use crate::address::Endpoint;
use crate::frame::{FrameParser, ParserStats, RawFrame, MAX_FRAME_LEN};

/// Frames the writer of a TCP connection or a serial line holds before
/// newer ones are dropped (and counted in [`TransportStats::queue_full`]).
/// At 57600 baud 256 telemetry frames (44 bytes each) are 2 s of line time:
/// a deeper queue would only deliver staler frames, and an unbounded one
/// grows without limit when the line is slower than the sender.
pub const WRITER_QUEUE_FRAMES: usize = 256;

/// Byte streams a transport keeps state for at once: the TCP clients a
/// `tcpin` accepts (one more is refused, closed at once and counted in
/// [`TransportStats::streams_refused`]), and so the stream parsers it keeps.
/// A fleet is far smaller; the cap keeps a stranger opening connections from
/// growing the ground station without limit.
pub const MAX_STREAMS: usize = 64;

/// The most bytes a stream's parser holds at once: two frames' worth. Bytes
/// are fed in pieces of at most one frame and complete frames taken out after
/// each, so what stays is at most one incomplete frame plus one piece. UDP
/// needs no per-source state at all, because a frame never spans datagrams:
/// every datagram goes through one scratch parser that is empty afterwards.
pub const STREAM_PENDING_MAX: usize = 2 * MAX_FRAME_LEN;

/// A `tcpin` client that sends nothing for this long is disconnected and
/// counted in [`TransportStats::streams_expired`]; vehicles send a heartbeat
/// every second, so only a dead or hostile peer stays this quiet.
pub const STREAM_IDLE: Duration = Duration::from_secs(60);

/// Why a transport failed.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The host name did not resolve to any address.
    #[error("cannot resolve {0}")]
    Resolve(String),
    /// Binding, connecting or opening the device failed.
    #[error("cannot open {endpoint}")]
    Open {
        /// The endpoint being opened.
        endpoint: String,
        /// The operating system's reason.
        source: io::Error,
    },
    /// Opening the serial device failed.
    #[error("cannot open serial {endpoint}")]
    Serial {
        /// The endpoint being opened.
        endpoint: String,
        /// The serial library's reason.
        source: serialport::Error,
    },
    /// A read or write failed.
    #[error("transport I/O: {0}")]
    Io(io::Error),
    /// The reading side has gone (peer closed the stream, device vanished).
    #[error("transport closed")]
    Closed,
}

// By hand rather than `#[from]`, which would also make the I/O error the `source()`: printed
// with its chain it would then appear twice.
impl From<io::Error> for TransportError {
    fn from(e: io::Error) -> Self {
        TransportError::Io(e)
    }
}

/// Shorthand for transport results.
pub type Result<T, E = TransportError> = std::result::Result<T, E>;

/// Counters of a transport.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TransportStats {
    /// What the frame parser saw on the receive side.
    pub parser: ParserStats,
    /// Frames handed to the operating system or the writer (once per peer).
    pub frames_sent: u64,
    /// Frames that reached no peer: [`Dest::Remote`] on `udpin`/`tcpin`, an
    /// empty [`Dest::Peers`], or peers none of which is connected.
    pub no_route: u64,
    /// Frames whose write failed.
    pub send_errors: u64,
    /// Copies dropped because a writer's queue was full
    /// ([`WRITER_QUEUE_FRAMES`]): the line is slower than the sender.
    pub queue_full: u64,
    /// TCP connections a `tcpin` refused because it already had
    /// [`MAX_STREAMS`] clients.
    pub streams_refused: u64,
    /// TCP clients of a `tcpin` disconnected after [`STREAM_IDLE`] without
    /// a byte.
    pub streams_expired: u64,
    /// Datagrams the operating system dropped before we read them, because
    /// the socket's receive buffer was full (UDP on Linux, from
    /// `SO_RXQ_OVFL`; the count is known when the next datagram is read).
    pub kernel_drops: u64,
    /// Datagrams a `udpout` dropped unread because they came from an address other than
    /// the one peer it sends to: a stranger on the machine or the network.
    pub foreign: u64,
}

#[derive(Debug, Default)]
struct SendCounters {
    sent: AtomicU64,
    no_route: AtomicU64,
    errors: AtomicU64,
    queue_full: AtomicU64,
    streams_refused: AtomicU64,
    streams_expired: AtomicU64,
}

/// What a transport holds for its sources, from [`Transport::retained`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Retained {
    /// Stream parsers kept (at most [`MAX_STREAMS`] TCP clients, or the one
    /// stream of `tcpout` and serial); UDP keeps none.
    pub parsers: usize,
    /// Bytes those parsers and the datagram scratch parser have allocated.
    pub buffered_bytes: usize,
}

/// Where [`TransportSender::send_to`] writes a frame: the caller's routing
/// decision.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dest<'a> {
    /// The one fixed peer of `udpout`, `tcpout` and serial. `udpin` and
    /// `tcpin` have none: the frame is counted as `no_route` and dropped.
    Remote,
    /// Each of these peers of a `udpin` or `tcpin`, by the source addresses
    /// [`Transport::recv`] reported (typically
    /// [`PeerTable::route`](crate::route::PeerTable::route)). A frame that
    /// reaches none of them (an empty list, TCP clients that have gone) is
    /// counted as `no_route`. On a transport with a fixed peer there is only
    /// one place to write: the list is not consulted and the frame goes to
    /// that peer, so "reply to where it came from" works on every transport.
    Peers(&'a [SocketAddr]),
}

impl<'a> Dest<'a> {
    /// The single peer at `addr`.
    pub fn peer(addr: &'a SocketAddr) -> Dest<'a> {
        Dest::Peers(std::slice::from_ref(addr))
    }
}

/// The sending end of a writer's queue.
type Writer = mpsc::Sender<Vec<u8>>;

/// Hands one copy to a writer, counted in `out` as sent or as found the queue full; false
/// when the writer has gone.
fn enqueue(w: &Writer, frame: &[u8], out: &mut Outcome) -> bool {
    match w.try_send(frame.to_vec()) {
        Ok(()) => out.sent += 1,
        Err(mpsc::error::TrySendError::Full(_)) => out.full += 1,
        Err(mpsc::error::TrySendError::Closed(_)) => return false,
    }
    true
}

/// Where sent bytes go.
#[derive(Debug)]
enum Tx {
    /// A UDP socket (std, so sends work outside the runtime), with the fixed
    /// peer for `udpout`, or `None` for `udpin`, where the caller names peers.
    Udp {
        sock: std::net::UdpSocket,
        fixed: Option<SocketAddr>,
    },
    /// One byte stream (serial, tcpout) fed through its writer.
    Single(Writer),
    /// TCP clients of a `tcpin`, each with its writer.
    Clients(Arc<Mutex<HashMap<SocketAddr, Writer>>>),
}

/// The sending half of a transport; cheap to clone, usable from any thread.
#[derive(Debug, Clone)]
pub struct TransportSender {
    tx: Arc<Tx>,
    counters: Arc<SendCounters>,
}

/// What one send did, before it is counted.
#[derive(Default)]
struct Outcome {
    sent: u64,
    full: u64,
}

impl TransportSender {
    /// Send one frame to `dest`. Returns how many peers it was handed to.
    /// A frame that reaches no peer is counted (`no_route`, or `queue_full`
    /// when a writer had no room) and dropped, not an error: a vehicle that
    /// has not spoken yet simply cannot be reached, and a slow line must not
    /// hold up the caller. A failed write is an error, counted in
    /// `send_errors`.
    pub fn send_to(&self, frame: &[u8], dest: Dest<'_>) -> Result<usize> {
        let mut out = Outcome::default();
        let r = self.write(frame, dest, &mut out);
        let c = &self.counters;
        c.sent.fetch_add(out.sent, Ordering::Relaxed);
        c.queue_full.fetch_add(out.full, Ordering::Relaxed);
        match &r {
            Err(_) => c.errors.fetch_add(1, Ordering::Relaxed),
            Ok(()) if out.sent == 0 && out.full == 0 => c.no_route.fetch_add(1, Ordering::Relaxed),
            Ok(()) => 0,
        };
        r.map(|()| out.sent as usize)
    }

    fn write(&self, frame: &[u8], dest: Dest<'_>, out: &mut Outcome) -> Result<()> {
        let peers = match dest {
            Dest::Remote => &[][..],
            Dest::Peers(p) => p,
        };
        match &*self.tx {
            Tx::Udp { sock, fixed } => {
                for to in fixed.as_ref().map_or(peers, std::slice::from_ref) {
                    udp_send(sock, frame, *to)?;
                    out.sent += 1;
                }
            }
            Tx::Single(w) => {
                if !enqueue(w, frame, out) {
                    return Err(TransportError::Closed);
                }
            }
            Tx::Clients(clients) => {
                let clients = clients.lock().unwrap_or_else(|e| e.into_inner());
                // A client that has gone is no route to it.
                for w in peers.iter().filter_map(|to| clients.get(to)) {
                    enqueue(w, frame, out);
                }
            }
        }
        Ok(())
    }
}

/// Send a datagram on a non-blocking socket. A full socket buffer is rare on
/// a real link and brief; retrying for a moment beats dropping the frame.
fn udp_send(sock: &std::net::UdpSocket, frame: &[u8], to: SocketAddr) -> io::Result<()> {
    for _ in 0..1000 {
        match sock.send_to(frame, to) {
            Ok(_) => return Ok(()),
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => std::thread::yield_now(),
            Err(e) => return Err(e),
        }
    }
    Err(io::ErrorKind::WouldBlock.into())
}

/// The kernel's count of datagrams dropped on a UDP socket for want of
/// buffer space, read with every datagram (`SO_RXQ_OVFL`).
#[cfg(target_os = "linux")]
mod kernel_drops {
    use nix::sys::socket::{
        recvmsg, setsockopt, sockopt, ControlMessageOwned, MsgFlags, SockaddrStorage,
    };
    use std::io::{self, IoSliceMut};
    use std::net::{SocketAddr, SocketAddrV4, SocketAddrV6};
    use std::os::fd::{AsFd, AsRawFd};

    /// Asks the kernel to report its drop count with every datagram, and asks for a receive
    /// buffer of [`RECV_BUFFER`] bytes (the kernel caps it at net.core.rmem_max; a smaller
    /// buffer is no error), so a fleet's telemetry bursts are not dropped at the socket.
    pub fn enable(sock: &impl AsFd) -> io::Result<()> {
        let _ = setsockopt(sock, sockopt::RcvBuf, &RECV_BUFFER);
        setsockopt(sock, sockopt::RxqOvfl, &1).map_err(io::Error::from)
    }

    /// The receive buffer asked for [bytes]: about 4000 small datagrams at the kernel's
    /// accounting, 20 ms of a hundred vehicles' telemetry.
    pub const RECV_BUFFER: usize = 4 << 20;

    /// One datagram: its length, its source and the socket's drop count
    /// so far (`None` when the kernel sent none: nothing dropped yet).
    pub fn recv(
        sock: &impl AsRawFd,
        buf: &mut [u8],
    ) -> io::Result<(usize, SocketAddr, Option<u32>)> {
        let mut iov = [IoSliceMut::new(buf)];
        let mut cmsg = nix::cmsg_space!(u32);
        let msg = recvmsg::<SockaddrStorage>(
            sock.as_raw_fd(),
            &mut iov,
            Some(&mut cmsg),
            MsgFlags::empty(),
        )
        .map_err(io::Error::from)?;
        let mut drops = None;
        for c in msg.cmsgs().map_err(io::Error::from)? {
            if let ControlMessageOwned::RxqOvfl(n) = c {
                drops = Some(n);
            }
        }
        let from = msg
            .address
            .and_then(|a| match a.as_sockaddr_in() {
                Some(v4) => Some(SocketAddrV4::from(*v4).into()),
                None => a.as_sockaddr_in6().map(|v6| SocketAddrV6::from(*v6).into()),
            })
            .ok_or_else(|| io::Error::other("datagram without an IP source address"))?;
        Ok((msg.bytes, from, drops))
    }
}

/// Receives one datagram and the kernel's drop count so far.
async fn udp_recv(
    sock: &UdpSocket,
    buf: &mut [u8],
) -> io::Result<(usize, SocketAddr, Option<u32>)> {
    #[cfg(target_os = "linux")]
    {
        sock.async_io(tokio::io::Interest::READABLE, || {
            kernel_drops::recv(sock, buf)
        })
        .await
    }
    #[cfg(not(target_os = "linux"))]
    {
        let (n, from) = sock.recv_from(buf).await?;
        Ok((n, from, None))
    }
}

/// Where received bytes come from.
enum Rx {
    /// A UDP socket and, for `udpout`, the one peer datagrams are taken from.
    Udp(UdpSocket, Option<SocketAddr>),
    /// Chunks from reader tasks or threads, tagged with the source address
    /// (`None` for serial).
    Chunks(mpsc::UnboundedReceiver<(Vec<u8>, Option<SocketAddr>)>),
}

/// An open transport.
pub struct Transport {
    endpoint: Endpoint,
    local_addr: Option<SocketAddr>,
    rx: Rx,
    /// One parser per byte stream so interleaved streams never mix (at most
    /// [`MAX_STREAMS`] TCP clients, each holding at most
    /// [`STREAM_PENDING_MAX`] bytes).
    parsers: HashMap<Option<SocketAddr>, FrameParser>,
    /// The one parser every datagram goes through; empty between datagrams.
    datagrams: FrameParser,
    /// Counters of parsers whose source has gone.
    retired: ParserStats,
    ready: VecDeque<(RawFrame, Option<SocketAddr>)>,
    sender: TransportSender,
    /// Tells the serial reader thread to stop.
    stop: Arc<AtomicBool>,
    buf: Vec<u8>,
    /// The kernel's drop count on a UDP socket, as last reported.
    kernel_drops: u64,
    /// Datagrams a `udpout` took from no one but its peer.
    foreign: u64,
}

impl std::fmt::Debug for Transport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Transport")
            .field("endpoint", &self.endpoint)
            .field("local_addr", &self.local_addr)
            .finish_non_exhaustive()
    }
}

/// Where a `udpout` to `peer` binds: the loopback interface when the peer is on it (nothing
/// off the machine can then reach the socket at all), every interface otherwise, on an
/// ephemeral port either way. What it then takes in is only what its peer sends
/// ([`TransportStats::foreign`]).
fn udpout_bind(peer: SocketAddr) -> SocketAddr {
    let ip: std::net::IpAddr = match (peer.ip().is_loopback(), peer.is_ipv4()) {
        (true, true) => std::net::Ipv4Addr::LOCALHOST.into(),
        (true, false) => std::net::Ipv6Addr::LOCALHOST.into(),
        (false, true) => std::net::Ipv4Addr::UNSPECIFIED.into(),
        (false, false) => std::net::Ipv6Addr::UNSPECIFIED.into(),
    };
    (ip, 0).into()
}

async fn resolve(host: &str, port: u16) -> Result<SocketAddr> {
    // Brackets are how IPv6 literals are written in addresses; the resolver
    // wants them for "host:port" too.
    let name = format!("{host}:{port}");
    let first = tokio::net::lookup_host(name.as_str()).await.ok();
    first
        .and_then(|mut addrs| addrs.next())
        .ok_or(TransportError::Resolve(name))
}

impl Transport {
    /// Bind, connect or open `endpoint`. Must run inside a tokio runtime.
    pub async fn open(endpoint: &Endpoint) -> Result<Transport> {
        Self::open_with(endpoint, STREAM_IDLE).await
    }

    async fn open_with(endpoint: &Endpoint, idle: Duration) -> Result<Transport> {
        let open_err = |source| TransportError::Open {
            endpoint: endpoint.to_string(),
            source,
        };
        let stop = Arc::new(AtomicBool::new(false));
        let counters = Arc::<SendCounters>::default();
        let (tx, rx, local_addr) = match endpoint {
            Endpoint::UdpIn { host, port } | Endpoint::UdpOut { host, port } => {
                let addr = resolve(host, *port).await?;
                let (bind, fixed) = if matches!(endpoint, Endpoint::UdpIn { .. }) {
                    (addr, None)
                } else {
                    (udpout_bind(addr), Some(addr))
                };
                let sock = std::net::UdpSocket::bind(bind).map_err(open_err)?;
                sock.set_nonblocking(true).map_err(open_err)?;
                #[cfg(target_os = "linux")]
                kernel_drops::enable(&sock).map_err(open_err)?;
                let recv =
                    UdpSocket::from_std(sock.try_clone().map_err(open_err)?).map_err(open_err)?;
                let local = sock.local_addr().map_err(open_err)?;
                (Tx::Udp { sock, fixed }, Rx::Udp(recv, fixed), Some(local))
            }
            Endpoint::TcpOut { host, port } => {
                let addr = resolve(host, *port).await?;
                let stream = TcpStream::connect(addr).await.map_err(open_err)?;
                stream.set_nodelay(true).map_err(open_err)?;
                let local = stream.local_addr().map_err(open_err)?;
                let (chunk_tx, chunk_rx) = mpsc::unbounded_channel();
                let w = spawn_tcp(stream, addr, chunk_tx, None, None);
                (Tx::Single(w), Rx::Chunks(chunk_rx), Some(local))
            }
            Endpoint::TcpIn { host, port } => {
                let addr = resolve(host, *port).await?;
                let listener = TcpListener::bind(addr).await.map_err(open_err)?;
                let local = listener.local_addr().map_err(open_err)?;
                let (chunk_tx, chunk_rx) = mpsc::unbounded_channel();
                let clients = Arc::new(Mutex::new(HashMap::new()));
                tokio::spawn(accept_loop(
                    listener,
                    chunk_tx,
                    clients.clone(),
                    counters.clone(),
                    idle,
                ));
                (Tx::Clients(clients), Rx::Chunks(chunk_rx), Some(local))
            }
            Endpoint::Serial { path, baud } => {
                let (w, chunk_rx) = open_serial(path, *baud, stop.clone()).map_err(|source| {
                    TransportError::Serial {
                        endpoint: endpoint.to_string(),
                        source,
                    }
                })?;
                (Tx::Single(w), Rx::Chunks(chunk_rx), None)
            }
        };
        Ok(Transport {
            endpoint: endpoint.clone(),
            local_addr,
            rx,
            parsers: HashMap::new(),
            datagrams: FrameParser::new(),
            retired: ParserStats::default(),
            ready: VecDeque::new(),
            sender: TransportSender {
                tx: Arc::new(tx),
                counters,
            },
            stop,
            buf: vec![0u8; 65536],
            kernel_drops: 0,
            foreign: 0,
        })
    }

    /// The endpoint as opened, with the real port where 0 was asked for on
    /// `udpin` or `tcpin`.
    pub fn endpoint(&self) -> Endpoint {
        match (&self.endpoint, self.local_addr) {
            (Endpoint::UdpIn { .. } | Endpoint::TcpIn { .. }, Some(a)) => {
                self.endpoint.with_port(a.port())
            }
            _ => self.endpoint.clone(),
        }
    }

    /// The local socket address (the bound port for `udpin`/`tcpin`, the
    /// ephemeral port for `udpout`/`tcpout`); `None` for serial.
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.local_addr
    }

    /// A sending handle usable from any thread.
    pub fn sender(&self) -> TransportSender {
        self.sender.clone()
    }

    /// Send one frame; see [`TransportSender::send_to`].
    pub fn send_to(&self, frame: &[u8], dest: Dest<'_>) -> Result<usize> {
        self.sender.send_to(frame, dest)
    }

    /// The next valid frame and, for network transports, where it came from
    /// (the address to name in [`Dest::Peers`] to answer it). Cancel-safe: a
    /// frame is either returned or kept for the next call.
    pub async fn recv(&mut self) -> Result<(RawFrame, Option<SocketAddr>)> {
        loop {
            if let Some(item) = self.ready.pop_front() {
                return Ok(item);
            }
            match &mut self.rx {
                Rx::Udp(sock, peer) => {
                    let (n, from, drops) = udp_recv(sock, &mut self.buf).await?;
                    if let Some(d) = drops {
                        // The kernel's counter is per socket and only grows
                        // (modulo 2^32).
                        self.kernel_drops = self.kernel_drops.max(u64::from(d));
                    }
                    // A `udpout` talks to one peer: whatever else reaches its
                    // port is a stranger's, and is not even parsed.
                    if peer.is_some_and(|p| p != from) {
                        self.foreign += 1;
                        continue;
                    }
                    // A frame never spans datagrams: nothing of one is kept
                    // for the next, whichever source sends it.
                    let p = &mut self.datagrams;
                    p.push(&self.buf[..n]);
                    for f in p.finish() {
                        self.ready.push_back((f, Some(from)));
                    }
                }
                Rx::Chunks(rx) => {
                    let (chunk, from) = rx.recv().await.ok_or(TransportError::Closed)?;
                    if chunk.is_empty() {
                        // A stream closed: retire its parser.
                        if let Some(p) = self.parsers.remove(&from) {
                            self.retired.add(&p.stats());
                        }
                        continue;
                    }
                    let p = self.parsers.entry(from).or_default();
                    // One frame's worth at a time keeps what the parser holds
                    // under STREAM_PENDING_MAX, however large the chunk.
                    for piece in chunk.chunks(MAX_FRAME_LEN) {
                        p.push(piece);
                        while let Some(f) = p.next_frame() {
                            self.ready.push_back((f, from));
                        }
                    }
                    debug_assert!(p.pending_len() < MAX_FRAME_LEN);
                }
            }
        }
    }

    /// What the transport holds for its sources now: bounded by
    /// [`MAX_STREAMS`] and [`STREAM_PENDING_MAX`] however many sources speak.
    pub fn retained(&self) -> Retained {
        Retained {
            parsers: self.parsers.len(),
            buffered_bytes: self.datagrams.buffered_bytes()
                + self
                    .parsers
                    .values()
                    .map(FrameParser::buffered_bytes)
                    .sum::<usize>(),
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> TransportStats {
        let mut parser = self.retired;
        parser.add(&self.datagrams.stats());
        for p in self.parsers.values() {
            parser.add(&p.stats());
        }
        let c = &self.sender.counters;
        TransportStats {
            parser,
            frames_sent: c.sent.load(Ordering::Relaxed),
            no_route: c.no_route.load(Ordering::Relaxed),
            send_errors: c.errors.load(Ordering::Relaxed),
            queue_full: c.queue_full.load(Ordering::Relaxed),
            streams_refused: c.streams_refused.load(Ordering::Relaxed),
            streams_expired: c.streams_expired.load(Ordering::Relaxed),
            kernel_drops: self.kernel_drops,
            foreign: self.foreign,
        }
    }
}

impl Drop for Transport {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Run one TCP connection: a reader task feeding `chunks` and a writer task
/// draining the returned queue. An empty chunk marks the end of the stream.
/// With `idle`, a peer silent that long is disconnected and `on_idle` runs.
fn spawn_tcp(
    stream: TcpStream,
    peer: SocketAddr,
    chunks: mpsc::UnboundedSender<(Vec<u8>, Option<SocketAddr>)>,
    on_close: Option<Box<dyn FnOnce() + Send>>,
    idle: Option<(Duration, Box<dyn FnOnce() + Send>)>,
) -> Writer {
    let (mut rd, mut wr) = stream.into_split();
    let (w_tx, mut w_rx) = mpsc::channel::<Vec<u8>>(WRITER_QUEUE_FRAMES);
    tokio::spawn(async move {
        while let Some(bytes) = w_rx.recv().await {
            if wr.write_all(&bytes).await.is_err() {
                break;
            }
        }
    });
    tokio::spawn(async move {
        let mut buf = vec![0u8; 4096];
        let (limit, mut on_idle) = idle.unzip();
        loop {
            let read = match limit {
                Some(d) => match tokio::time::timeout(d, rd.read(&mut buf)).await {
                    Ok(r) => r,
                    Err(_) => {
                        if let Some(f) = on_idle.take() {
                            f();
                        }
                        break;
                    }
                },
                None => rd.read(&mut buf).await,
            };
            match read {
                Ok(0) | Err(_) => break,
                Ok(n) => {
                    if chunks.send((buf[..n].to_vec(), Some(peer))).is_err() {
                        break;
                    }
                }
            }
        }
        if let Some(f) = on_close {
            f();
        }
        let _ = chunks.send((Vec::new(), Some(peer)));
    });
    w_tx
}

async fn accept_loop(
    listener: TcpListener,
    chunks: mpsc::UnboundedSender<(Vec<u8>, Option<SocketAddr>)>,
    clients: Arc<Mutex<HashMap<SocketAddr, Writer>>>,
    counters: Arc<SendCounters>,
    idle: Duration,
) {
    loop {
        let Ok((stream, addr)) = listener.accept().await else {
            continue;
        };
        if chunks.is_closed() {
            return;
        }
        // The client table is the bound: a client leaves it when its reader
        // ends, before the end of its stream reaches the parsers.
        let mut table = clients.lock().unwrap_or_else(|e| e.into_inner());
        if table.len() >= MAX_STREAMS {
            drop(table);
            // Counted before the close, so whoever sees the close sees
            // the count.
            counters.streams_refused.fetch_add(1, Ordering::Relaxed);
            drop(stream);
            continue;
        }
        let _ = stream.set_nodelay(true);
        let c = clients.clone();
        let on_close = Box::new(move || {
            c.lock().unwrap_or_else(|e| e.into_inner()).remove(&addr);
        });
        let k = counters.clone();
        let on_idle = Box::new(move || {
            k.streams_expired.fetch_add(1, Ordering::Relaxed);
        });
        let w = spawn_tcp(
            stream,
            addr,
            chunks.clone(),
            Some(on_close),
            Some((idle, on_idle)),
        );
        table.insert(addr, w);
    }
}

type SerialChannels = (
    Writer,
    mpsc::UnboundedReceiver<(Vec<u8>, Option<SocketAddr>)>,
);

/// Open a serial device in raw mode with a reader and a writer thread, since
/// the serial library is blocking. The reader wakes every 50 ms to notice
/// `stop`; the writer ends when its channel closes.
fn open_serial(path: &str, baud: u32, stop: Arc<AtomicBool>) -> serialport::Result<SerialChannels> {
    use io::ErrorKind::{Interrupted, TimedOut};
    // open_native puts the line in raw mode (cfmakeraw), so 0x0A, 0x0D,
    // 0x11 and 0x13 pass unchanged, which a pseudo-terminal needs too.
    let mut reader = serialport::new(path, baud)
        .timeout(Duration::from_millis(50))
        .open_native()?;
    let mut writer = reader.try_clone_native()?;
    let (chunk_tx, chunk_rx) = mpsc::unbounded_channel();
    let (w_tx, mut w_rx) = mpsc::channel::<Vec<u8>>(WRITER_QUEUE_FRAMES);
    let spawn_err =
        |e: io::Error| serialport::Error::new(serialport::ErrorKind::Io(e.kind()), e.to_string());
    std::thread::Builder::new()
        .name(format!("serial-rd {path}"))
        .spawn(move || {
            let mut buf = [0u8; 4096];
            while !stop.load(Ordering::Relaxed) && !chunk_tx.is_closed() {
                match reader.read(&mut buf) {
                    Ok(0) => continue,
                    Ok(n) => {
                        if chunk_tx.send((buf[..n].to_vec(), None)).is_err() {
                            break;
                        }
                    }
                    Err(e) if matches!(e.kind(), TimedOut | Interrupted) => continue,
                    Err(e) => {
                        tracing::warn!("serial read failed: {e}");
                        break;
                    }
                }
            }
        })
        .map_err(spawn_err)?;
    std::thread::Builder::new()
        .name(format!("serial-wr {path}"))
        .spawn(move || {
            while let Some(bytes) = w_rx.blocking_recv() {
                if let Err(e) = writer.write_all(&bytes).and_then(|_| writer.flush()) {
                    tracing::warn!("serial write failed: {e}");
                    break;
                }
            }
        })
        .map_err(spawn_err)?;
    Ok((w_tx, chunk_rx))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::encode_v2;
    use crate::route::PeerTable;
    use mavlink::dialects::common::{MavMessage, TIMESYNC_DATA};
    use tokio::time::timeout;

    const T: Duration = Duration::from_secs(5);

    fn frame(sysid: u8, tc1: i64) -> Vec<u8> {
        encode_v2(
            &MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1,
                ts1: 7,
                ..Default::default()
            }),
            sysid,
            1,
            0,
        )
    }

    async fn udpin() -> Transport {
        Transport::open(&"udpin:127.0.0.1:0".parse().unwrap())
            .await
            .unwrap()
    }

    async fn udpout_to(t: &Transport) -> Transport {
        let port = t.local_addr().unwrap().port();
        Transport::open(&format!("udpout:127.0.0.1:{port}").parse().unwrap())
            .await
            .unwrap()
    }

    #[tokio::test]
    async fn udp_pair_exchanges_frames_and_counts_garbage() {
        let mut server = udpin().await;
        assert_ne!(server.endpoint().host_port().unwrap().1, 0);
        let mut client = udpout_to(&server).await;
        // Garbage and a broken frame around a good one in one datagram.
        let mut dgram = vec![0x00, 0x11, 0x13];
        let mut broken = frame(1, 5);
        broken[11] ^= 1;
        dgram.extend_from_slice(&broken);
        dgram.extend_from_slice(&frame(1, 6));
        assert_eq!(client.send_to(&dgram, Dest::Remote).unwrap(), 1);
        let (f, from) = timeout(T, server.recv()).await.unwrap().unwrap();
        assert_eq!(f.bytes(), &frame(1, 6)[..]);
        // udpout to a loopback peer binds loopback; the server sees it there.
        assert!(client.local_addr().unwrap().ip().is_loopback());
        let port = client.local_addr().unwrap().port();
        let from = from.unwrap();
        assert_eq!(from, SocketAddr::from(([127, 0, 0, 1], port)));
        let s = server.stats();
        assert_eq!((s.parser.frames_ok, s.parser.bad_crc), (1, 1));
        // And back, to where it came from.
        assert_eq!(
            server.send_to(&frame(255, 8), Dest::peer(&from)).unwrap(),
            1
        );
        let (f, _) = timeout(T, client.recv()).await.unwrap().unwrap();
        assert_eq!(f.bytes(), &frame(255, 8)[..]);
        // No peer named, or the fixed peer a udpin does not have: dropped and counted.
        assert_eq!(server.send_to(&frame(255, 9), Dest::Peers(&[])).unwrap(), 0);
        assert_eq!(server.send_to(&frame(255, 9), Dest::Remote).unwrap(), 0);
        let s = server.stats();
        assert_eq!((s.frames_sent, s.no_route, s.send_errors), (1, 2, 0));
        // udpout has one peer, whatever the caller names.
        let elsewhere = SocketAddr::from(([127, 0, 0, 1], 9));
        for dest in [Dest::peer(&elsewhere), Dest::Peers(&[])] {
            assert_eq!(client.send_to(&frame(1, 10), dest).unwrap(), 1);
            let (f, _) = timeout(T, server.recv()).await.unwrap().unwrap();
            assert_eq!(f.bytes(), &frame(1, 10)[..]);
        }
        assert_eq!(client.stats().frames_sent, 3);
    }

    #[tokio::test]
    async fn a_udpout_takes_datagrams_from_its_peer_only() {
        let mut server = udpin().await;
        let mut client = udpout_to(&server).await;
        let to_client = client.local_addr().unwrap();
        // Its peer's frames come through, wherever the stranger's went.
        client.send_to(&frame(1, 1), Dest::Remote).unwrap();
        let (_, from) = timeout(T, server.recv()).await.unwrap().unwrap();
        let stranger = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        for i in 0..3 {
            stranger.send_to(&frame(255, 100 + i), to_client).unwrap();
        }
        server
            .send_to(&frame(255, 2), Dest::peer(&from.unwrap()))
            .unwrap();
        let (f, from) = timeout(T, client.recv()).await.unwrap().unwrap();
        assert_eq!(
            f.bytes(),
            &frame(255, 2)[..],
            "the stranger's frames were dropped"
        );
        assert_eq!(from, Some(server.local_addr().unwrap()));
        let s = client.stats();
        assert_eq!((s.foreign, s.parser.frames_ok), (3, 1));
    }

    #[test]
    fn a_udpout_binds_loopback_for_a_loopback_peer_only() {
        let v4 = |a: [u8; 4]| SocketAddr::from((a, 14550));
        assert_eq!(udpout_bind(v4([127, 0, 0, 1])).to_string(), "127.0.0.1:0");
        assert_eq!(udpout_bind(v4([192, 168, 1, 9])).to_string(), "0.0.0.0:0");
        let v6: SocketAddr = "[::1]:14550".parse().unwrap();
        assert_eq!(udpout_bind(v6).to_string(), "[::1]:0");
    }

    #[tokio::test]
    async fn udpin_writes_to_the_peers_the_caller_routes_to() {
        let mut server = udpin().await;
        let mut v1 = udpout_to(&server).await;
        let mut v2 = udpout_to(&server).await;
        v1.send_to(&frame(1, 1), Dest::Remote).unwrap();
        v2.send_to(&frame(2, 1), Dest::Remote).unwrap();
        // The caller learns where each system speaks from.
        let mut table = PeerTable::new();
        for _ in 0..2 {
            let (f, from) = timeout(T, server.recv()).await.unwrap().unwrap();
            table.learn(f.sysid(), from.unwrap(), 0.0);
        }
        assert_eq!(table.len(), 2);
        let send =
            |tc1, target| server.send_to(&frame(255, tc1), Dest::Peers(&table.route(target)));
        assert_eq!(send(10, 1).unwrap(), 1);
        assert_eq!(send(20, 2).unwrap(), 1);
        assert_eq!(send(30, 0).unwrap(), 2);
        let got = |f: RawFrame| match f.decode().unwrap() {
            MavMessage::TIMESYNC(d) => d.tc1,
            _ => -1,
        };
        let mut a = Vec::new();
        let mut b = Vec::new();
        for _ in 0..2 {
            a.push(got(timeout(T, v1.recv()).await.unwrap().unwrap().0));
            b.push(got(timeout(T, v2.recv()).await.unwrap().unwrap().0));
        }
        assert_eq!(a, vec![10, 30]);
        assert_eq!(b, vec![20, 30]);
        assert_eq!(server.stats().frames_sent, 4);
    }

    #[tokio::test]
    async fn tcp_pair_exchanges_frames() {
        let mut server = Transport::open(&"tcpin:127.0.0.1:0".parse().unwrap())
            .await
            .unwrap();
        let port = server.endpoint().host_port().unwrap().1;
        let mut client = Transport::open(&format!("tcpout:127.0.0.1:{port}").parse().unwrap())
            .await
            .unwrap();
        let f = frame(3, 1);
        // Split across writes: the stream parser reassembles.
        client.send_to(&f[..5], Dest::Remote).unwrap();
        client.send_to(&f[5..], Dest::Remote).unwrap();
        let (got, from) = timeout(T, server.recv()).await.unwrap().unwrap();
        assert_eq!(got.bytes(), &f[..]);
        let from = from.unwrap();
        assert_eq!(
            server.send_to(&frame(255, 2), Dest::peer(&from)).unwrap(),
            1
        );
        let (got, _) = timeout(T, client.recv()).await.unwrap().unwrap();
        assert_eq!(got.bytes(), &frame(255, 2)[..]);
        // A client that is not connected is no route.
        let stranger = SocketAddr::from(([127, 0, 0, 1], 9));
        assert_eq!(
            server
                .send_to(&frame(255, 3), Dest::peer(&stranger))
                .unwrap(),
            0
        );
        assert_eq!(server.send_to(&frame(255, 3), Dest::Remote).unwrap(), 0);
        assert_eq!(server.stats().no_route, 2);
    }

    #[cfg(target_os = "linux")]
    #[tokio::test]
    async fn datagrams_the_kernel_dropped_for_a_full_buffer_are_counted() {
        let mut server = udpin().await;
        let port = server.endpoint().host_port().unwrap().1;
        let client = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        // Far more than the receive buffer holds, sent while nobody reads.
        let sent = 20_000u64;
        let f = frame(7, 1);
        for _ in 0..sent {
            client.send_to(&f, ("127.0.0.1", port)).unwrap();
        }
        // What the buffer held reads back; none of it was queued after a
        // drop, so none carries a count yet.
        let mut queued = 0u64;
        while timeout(Duration::from_millis(200), server.recv())
            .await
            .is_ok()
        {
            queued += 1;
        }
        assert!(queued > 0 && queued < sent, "queued {queued} of {sent}");
        assert_eq!(server.stats().kernel_drops, 0);
        // The next datagram brings the kernel's count: every other one.
        client.send_to(&f, ("127.0.0.1", port)).unwrap();
        timeout(T, server.recv()).await.unwrap().unwrap();
        let s = server.stats();
        assert_eq!(s.kernel_drops, sent - queued);
        assert_eq!(s.parser.frames_ok, queued + 1);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_tcp_client_that_never_reads_fills_its_queue_not_the_sender() {
        let mut server = Transport::open(&"tcpin:127.0.0.1:0".parse().unwrap())
            .await
            .unwrap();
        let port = server.endpoint().host_port().unwrap().1;
        // A plain socket that connects, speaks once and never reads.
        let mut sink = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
        sink.write_all(&frame(7, 1)).unwrap();
        let (_, from) = timeout(T, server.recv()).await.unwrap().unwrap();
        let from = from.unwrap();
        // The writer task drains into the socket until the kernel's buffers
        // are full (a few MB on loopback, 60 kB a frame here), then waits;
        // after that only the queue takes frames.
        let n = 2000u64;
        let sender = server.sender();
        let flood = std::thread::spawn(move || {
            let big = vec![0u8; 60_000];
            for _ in 0..n {
                sender.send_to(&big, Dest::peer(&from)).unwrap();
            }
        });
        let waited = std::time::Instant::now();
        while !flood.is_finished() {
            assert!(waited.elapsed() < T, "the sender blocked");
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        let s = server.stats();
        assert_eq!(s.frames_sent + s.queue_full, n);
        assert!(s.queue_full > n / 2, "{s:?}");
        assert_eq!((s.no_route, s.send_errors), (0, 0));
        drop(sink);
    }

    #[tokio::test]
    async fn datagrams_from_thousands_of_sources_leave_nothing_behind() {
        let mut server = udpin().await;
        let to = server.local_addr().unwrap();
        // Each source sends one large datagram, garbage around one frame, and
        // goes; the old transport kept a parser with a 60 kB buffer for each.
        let n = 2000;
        let mut dgram = vec![0x55u8; 60_000];
        let f = frame(4, 1);
        dgram[30_000..30_000 + f.len()].copy_from_slice(&f);
        for i in 0..n {
            let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
            sock.send_to(&dgram, to).unwrap();
            let (got, _) = timeout(T, server.recv()).await.unwrap().unwrap();
            assert_eq!(got.bytes(), &f[..]);
            let r = server.retained();
            assert_eq!(r.parsers, 0, "after {i} sources");
            assert!(r.buffered_bytes <= 65_536, "after {i} sources: {r:?}");
        }
        let s = server.stats();
        assert_eq!(s.parser.frames_ok, n);
        assert_eq!(s.parser.bytes_discarded, n * (60_000 - f.len() as u64));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn tcpin_caps_its_clients_and_what_each_holds() {
        let mut server = Transport::open(&"tcpin:127.0.0.1:0".parse().unwrap())
            .await
            .unwrap();
        let port = server.endpoint().host_port().unwrap().1;
        let f = frame(5, 1);
        // Every client sends a frame, then one frame's first half, so each
        // parser holds something; the first also sends 100 kB of garbage
        // with a frame in the middle.
        let mut clients = Vec::new();
        for i in 0..MAX_STREAMS {
            let mut c = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
            if i == 0 {
                let mut junk = vec![0x55u8; 100_000];
                junk[50_000..50_000 + f.len()].copy_from_slice(&f);
                c.write_all(&junk).unwrap();
                timeout(T, server.recv()).await.unwrap().unwrap();
            }
            c.write_all(&f).unwrap();
            c.write_all(&f[..f.len() / 2]).unwrap();
            let (got, _) = timeout(T, server.recv()).await.unwrap().unwrap();
            assert_eq!(got.bytes(), &f[..]);
            clients.push(c);
        }
        // The clients beyond the cap are closed at once and counted.
        let mut extra = Vec::new();
        for _ in 0..5 {
            let mut c = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
            c.set_read_timeout(Some(T)).unwrap();
            let mut b = [0u8; 1];
            assert_eq!(
                c.read(&mut b).unwrap(),
                0,
                "a client beyond the cap was kept"
            );
            extra.push(c);
        }
        let s = server.stats();
        assert_eq!(s.streams_refused, 5);
        let r = server.retained();
        assert_eq!(r.parsers, MAX_STREAMS);
        assert!(
            r.buffered_bytes <= MAX_STREAMS * 2 * STREAM_PENDING_MAX,
            "{r:?}"
        );
        // A client that leaves makes room for another.
        drop(clients.pop());
        let waited = std::time::Instant::now();
        loop {
            let mut c = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
            c.write_all(&f).unwrap();
            if let Ok(Ok((got, _))) = timeout(Duration::from_millis(200), server.recv()).await {
                assert_eq!(got.bytes(), &f[..]);
                break;
            }
            assert!(waited.elapsed() < T, "no room after a client left");
        }
        assert!(server.retained().parsers <= MAX_STREAMS);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_silent_tcp_client_is_disconnected_and_counted() {
        let idle = Duration::from_millis(200);
        let mut server = Transport::open_with(&"tcpin:127.0.0.1:0".parse().unwrap(), idle)
            .await
            .unwrap();
        let port = server.endpoint().host_port().unwrap().1;
        let mut c = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
        let f = frame(6, 1);
        c.write_all(&f).unwrap();
        c.write_all(&f[..10]).unwrap();
        timeout(T, server.recv()).await.unwrap().unwrap();
        assert_eq!(server.retained().parsers, 1);
        // Silent past the limit: the server closes the connection, and the
        // end of the stream retires its parser.
        c.set_read_timeout(Some(T)).unwrap();
        let mut b = [0u8; 1];
        assert_eq!(c.read(&mut b).unwrap(), 0);
        assert!(timeout(Duration::from_millis(100), server.recv())
            .await
            .is_err());
        assert_eq!(server.stats().streams_expired, 1);
        assert_eq!(
            server.retained(),
            Retained {
                parsers: 0,
                buffered_bytes: 0
            }
        );
        assert_eq!(server.stats().parser.frames_ok, 1);
    }

    #[tokio::test]
    async fn frame_over_a_pty_pair() {
        let (mut master, slave) = serialport::TTYPort::pair().unwrap();
        // The transport opens the slave by path and locks it exclusively, so
        // the pair's own handle on it must go first; the master keeps the
        // pseudo-terminal alive.
        let path = serialport::SerialPort::name(&slave).unwrap();
        drop(slave);
        let mut t = Transport::open(&format!("serial:{path}:57600").parse().unwrap())
            .await
            .unwrap();
        // Bytes that a cooked terminal would eat or translate.
        let f = frame(9, 0x0A0D_1113);
        assert!(f.contains(&0x0A) && f.contains(&0x11));
        master.write_all(&f).unwrap();
        let (got, from) = timeout(T, t.recv()).await.unwrap().unwrap();
        assert_eq!((got.bytes(), from), (&f[..], None));

        t.send_to(&frame(255, 0x1311_0D0A), Dest::Remote).unwrap();
        let want = frame(255, 0x1311_0D0A);
        let mut back = vec![0u8; want.len()];
        serialport::SerialPort::set_timeout(&mut master, T).unwrap();
        master.read_exact(&mut back).unwrap();
        assert_eq!(back, want);
    }

    #[tokio::test]
    async fn a_serial_line_nobody_reads_drops_and_counts_the_excess() {
        let (master, slave) = serialport::TTYPort::pair().unwrap();
        let path = serialport::SerialPort::name(&slave).unwrap();
        drop(slave);
        let t = Transport::open(&format!("serial:{path}:57600").parse().unwrap())
            .await
            .unwrap();
        // The master never reads: the writer thread moves frames into the
        // pseudo-terminal until its buffer is full and the write blocks; after
        // that only the queue takes frames. Flooding from a plain thread, in
        // two rounds with time for the writer between them, shows the sender
        // itself never waits.
        let sender = t.sender();
        let (done_tx, done) = std::sync::mpsc::channel();
        let (go_tx, go) = std::sync::mpsc::channel::<()>();
        std::thread::spawn(move || {
            let f = frame(1, 0);
            for _ in 0..2 {
                for _ in 0..10_000 {
                    sender.send_to(&f, Dest::Remote).unwrap();
                }
                let _ = done_tx.send(());
                if go.recv().is_err() {
                    return;
                }
            }
        });
        done.recv_timeout(T).expect("the sender blocked");
        std::thread::sleep(Duration::from_millis(300));
        let first = t.stats();
        assert_eq!(first.frames_sent + first.queue_full, 10_000);
        go_tx.send(()).unwrap();
        done.recv_timeout(T).expect("the sender blocked");
        let s = t.stats();
        assert_eq!(s.frames_sent + s.queue_full, 20_000);
        // The line took some frames, the rest were dropped and counted.
        assert!(s.frames_sent > WRITER_QUEUE_FRAMES as u64, "{s:?}");
        assert!(s.queue_full > 10_000, "{s:?}");
        assert_eq!((s.no_route, s.send_errors), (0, 0));
        drop(master);
    }
}
