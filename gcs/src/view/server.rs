//! The view's HTTP server: one static page (`page.html`, compiled in), a few JSON documents and
//! a stream of server-sent events. GET and HEAD only; every bound is in [`Limits`].
//!
//! | path | what |
//! | --- | --- |
//! | `/` | the page |
//! | `/api/info` | the run ([`RunInfo`]) |
//! | `/api/snapshot` | the latest [`Snapshot`] (live) |
//! | `/api/history` | the last samples of the run so far, for a page opened late (live) |
//! | `/api/stream` | server-sent events: each new snapshot as `data:`, then `event: end` (live) |
//! | `/api/replay` | the whole run ([`super::replay::Replay`], replay) |
//!
//! Bounds: at most [`Limits::max_connections`] connections (more are closed at once), at
//! most [`Limits::max_streams`] streams (more get 503), request heads of at most
//! [`Limits::max_head_bytes`] (more get 431) that must arrive within
//! [`Limits::head_timeout`], and a connection that moves no byte either way for
//! [`Limits::idle_timeout`] (an idle keep-alive, or a client that stopped reading its
//! stream) is closed. Each stream holds one serialized snapshot at a time: a slow client
//! skips to the latest.

use super::{RunInfo, Snapshot};
use axum::extract::State;
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use std::collections::VecDeque;
use std::convert::Infallible;
use std::future::Future;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{watch, Semaphore};
use tokio::time::{Instant, Sleep};

/// How old a served `/api/history` may be.
pub const HISTORY_REFRESH: Duration = Duration::from_millis(250);

/// The page, served as it is.
pub const PAGE: &str = include_str!("page.html");

/// The server's bounds.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Open connections at most; the next ones are closed as soon as accepted.
    pub max_connections: usize,
    /// Event streams at most; the next requests get 503.
    pub max_streams: usize,
    /// A request head (request line and headers) larger than this gets 431.
    pub max_head_bytes: usize,
    /// A request head must arrive within this.
    pub head_timeout: Duration,
    /// A connection on which no byte moves either way for this long is closed.
    pub idle_timeout: Duration,
    /// Samples kept for `/api/history`.
    pub history: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_connections: 256,
            max_streams: 32,
            max_head_bytes: 16 * 1024,
            head_timeout: Duration::from_secs(5),
            idle_timeout: Duration::from_secs(15),
            history: 1200,
        }
    }
}

/// What the server counted.
#[derive(Debug, Default)]
pub struct ServerStats {
    /// Connections accepted and served.
    pub connections: AtomicU64,
    /// Connections closed at once: too many open.
    pub connections_refused: AtomicU64,
    /// Stream requests answered 503: too many streams.
    pub streams_refused: AtomicU64,
    /// Connections closed for idleness (or a client that stopped reading).
    pub idle_closed: AtomicU64,
    /// Connections closed to make room for a new one while every slot was taken: the one
    /// idle longest, if idle at least [`EVICT_IDLE`].
    pub evicted: AtomicU64,
}

/// With every connection slot taken, the connection idle longest is closed for a new client
/// once it has been idle this long: idle keep-alives cannot lock other clients out.
pub const EVICT_IDLE: Duration = Duration::from_secs(1);

/// What the accept loop sees of a connection: when a byte last moved, and the flag (with
/// its waker) that closes it.
#[derive(Default)]
struct ConnState {
    /// Milliseconds since the server started.
    last: AtomicU64,
    evict: std::sync::atomic::AtomicBool,
    waker: futures_util::task::AtomicWaker,
}

/// The open connections, by number.
type Registry = Arc<Mutex<std::collections::HashMap<u64, Arc<ConnState>>>>;

/// Closes the connection idle longest if it has been idle at least `idle` (at `now_ms`):
/// whether one was.
fn evict_idlest(registry: &Registry, now_ms: u64, idle: Duration) -> bool {
    let conns = registry.lock().unwrap_or_else(|e| e.into_inner());
    let idlest = conns
        .values()
        .filter(|c| !c.evict.load(Ordering::Relaxed))
        .min_by_key(|c| c.last.load(Ordering::Relaxed));
    match idlest {
        Some(c)
            if now_ms.saturating_sub(c.last.load(Ordering::Relaxed)) >= idle.as_millis() as u64 =>
        {
            c.evict.store(true, Ordering::Relaxed);
            c.waker.wake();
            true
        }
        _ => false,
    }
}

/// The position samples `/api/history` serves: the trails and time series of a page opened
/// while the run goes.
#[derive(Debug, Default, serde::Serialize)]
struct History {
    t: VecDeque<f64>,
    prediction_error: VecDeque<Option<f64>>,
    formation_error: VecDeque<Option<f64>>,
    /// Per vehicle (snapshot order), its positions.
    pos: Vec<VecDeque<Option<[f64; 2]>>>,
    /// The leader's predicted position at t + r.
    prediction: VecDeque<Option<[f64; 2]>>,
}

impl History {
    fn push(&mut self, s: &Snapshot, cap: usize) {
        let Some(t) = s.t else { return };
        if self.t.back().is_some_and(|last| *last >= t) {
            return;
        }
        if self.t.len() == cap {
            self.t.pop_front();
            self.prediction_error.pop_front();
            self.formation_error.pop_front();
            self.prediction.pop_front();
            for p in &mut self.pos {
                p.pop_front();
            }
        }
        self.t.push_back(t);
        self.prediction_error.push_back(s.prediction_error);
        self.formation_error.push_back(s.formation_error);
        self.prediction.push_back(s.prediction);
        let n = self.t.len();
        self.pos
            .resize_with(s.vehicles.len(), || VecDeque::from(vec![None; n - 1]));
        for (p, v) in self.pos.iter_mut().zip(&s.vehicles) {
            p.push_back(v.pos);
        }
    }
}

/// A document as serialized, and when.
type Serialized = (Instant, Arc<str>);

/// The shared state of the handlers.
#[derive(Clone)]
struct AppState {
    info: Arc<str>,
    /// The page's Content-Security-Policy (images also from the tile server, if any).
    csp: HeaderValue,
    /// The latest snapshot as JSON; `None` once the run is over and the last was sent.
    latest: watch::Receiver<Option<Arc<str>>>,
    history: Arc<Mutex<History>>,
    /// `/api/history` as last serialized and when: rebuilt at most every
    /// [`HISTORY_REFRESH`], so a crowd of clients costs one serialization, not one each.
    history_json: Arc<Mutex<Option<Serialized>>>,
    replay: Option<Arc<str>>,
    streams: Arc<Semaphore>,
    stats: Arc<ServerStats>,
}

/// A running server; dropping it stops it. It runs on a thread of its own with a runtime of
/// its own, at a lower scheduling priority (nice 10), so that no load on the HTTP side (a
/// crowd of clients, large documents) takes the control loop's runtime or its CPU.
pub struct Server {
    addr: SocketAddr,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
    stats: Arc<ServerStats>,
}

impl Server {
    /// The address it listens on (the real port when asked for port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The page's URL.
    pub fn url(&self) -> String {
        format!("http://{}/", self.addr)
    }

    /// What it counted.
    pub fn stats(&self) -> &ServerStats {
        &self.stats
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Work the server's own runtime runs besides accepting (the live view's serializer).
type Background = Pin<Box<dyn Future<Output = ()> + Send>>;

/// Serves the live view of `snapshots` (the control loop's [`super::LiveView`]) on `addr`.
/// Each new snapshot is serialized once, here, off the control loop.
pub async fn serve_live(
    addr: SocketAddr,
    info: &RunInfo,
    mut snapshots: watch::Receiver<Arc<Snapshot>>,
    limits: Limits,
) -> anyhow::Result<Server> {
    let (latest_tx, latest) = watch::channel::<Option<Arc<str>>>(None);
    let history = Arc::new(Mutex::new(History::default()));
    let hist = history.clone();
    let serializer: Background = Box::pin(async move {
        // Until the publisher is gone: the run is over.
        while snapshots.changed().await.is_ok() {
            let snap = snapshots.borrow_and_update().clone();
            let json: Arc<str> = match serde_json::to_string(&*snap) {
                Ok(j) => j.into(),
                Err(e) => {
                    tracing::warn!("view: snapshot does not serialize: {e}");
                    continue;
                }
            };
            hist.lock()
                .unwrap_or_else(|e| e.into_inner())
                .push(&snap, limits.history);
            latest_tx.send_replace(Some(json));
        }
    });
    let state = AppState {
        info: serde_json::to_string(info)?.into(),
        csp: csp(info)?,
        latest,
        history,
        history_json: Arc::default(),
        replay: None,
        streams: Arc::new(Semaphore::new(limits.max_streams)),
        stats: Arc::default(),
    };
    start(addr, state, limits, Some(serializer))
}

/// Serves a finished run: `info` and the whole run as JSON (`/api/replay`).
pub async fn serve_replay(
    addr: SocketAddr,
    info: &RunInfo,
    replay_json: String,
    limits: Limits,
) -> anyhow::Result<Server> {
    let (_, latest) = watch::channel::<Option<Arc<str>>>(None);
    let state = AppState {
        info: serde_json::to_string(info)?.into(),
        csp: csp(info)?,
        latest,
        history: Arc::default(),
        history_json: Arc::default(),
        replay: Some(replay_json.into()),
        streams: Arc::new(Semaphore::new(limits.max_streams)),
        stats: Arc::default(),
    };
    start(addr, state, limits, None)
}

/// Whether a request's `Host` names this loopback server (`127.0.0.1`, `localhost` or
/// `[::1]`, with `port` or none): a page from elsewhere that rebinds its own name to 127.0.0.1
/// sends its own name, and is refused, so it cannot read the fleet's positions.
pub fn loopback_host(host: Option<&str>, port: u16) -> bool {
    let Some(h) = host else { return false };
    // `[v6]:port`, `name:port` or a bare name.
    let (name, rest) = if h.starts_with('[') {
        match h.find(']') {
            Some(i) => h.split_at(i + 1),
            None => return false,
        }
    } else {
        match h.find(':') {
            Some(i) => h.split_at(i),
            None => (h, ""),
        }
    };
    let port_ok = match rest.strip_prefix(':') {
        Some(p) => p.parse::<u16>() == Ok(port),
        None => rest.is_empty(),
    };
    port_ok
        && matches!(
            name.to_ascii_lowercase().as_str(),
            "127.0.0.1" | "localhost" | "[::1]"
        )
}

/// The routes; on a loopback address (`loopback_port`), only requests whose `Host` names it.
fn router(state: AppState, loopback_port: Option<u16>) -> Router {
    let app = Router::new()
        .route("/", get(page))
        .route("/index.html", get(page))
        .route("/favicon.svg", get(icon))
        .route("/favicon.ico", get(icon))
        .route("/api/info", get(info))
        .route("/api/snapshot", get(snapshot))
        .route("/api/history", get(history))
        .route("/api/stream", get(stream))
        .route("/api/replay", get(replay))
        .fallback(not_found)
        .with_state(state);
    match loopback_port {
        None => app,
        Some(port) => app.layer(axum::middleware::from_fn(
            move |req: axum::extract::Request, next: axum::middleware::Next| async move {
                let host = req
                    .headers()
                    .get(header::HOST)
                    .and_then(|h| h.to_str().ok());
                if loopback_host(host, port) {
                    next.run(req).await
                } else {
                    (
                        StatusCode::FORBIDDEN,
                        "this view answers only requests for 127.0.0.1, localhost or [::1]\n",
                    )
                        .into_response()
                }
            },
        )),
    }
}

/// Binds `addr` and runs the server (and `background`) on a thread of its own.
fn start(
    addr: SocketAddr,
    state: AppState,
    limits: Limits,
    background: Option<Background>,
) -> anyhow::Result<Server> {
    let listener = std::net::TcpListener::bind(addr)
        .map_err(|e| anyhow::anyhow!("--http {addr}: cannot listen: {e}"))?;
    listener.set_nonblocking(true)?;
    let addr = listener.local_addr()?;
    let stats = state.stats.clone();
    let app = router(state, addr.ip().is_loopback().then_some(addr.port()));
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let accept_stats = stats.clone();
    let thread = std::thread::Builder::new()
        .name("view".into())
        .spawn(move || {
            // Below the control loop: when the machine is short of CPU, the view waits.
            // SAFETY: setpriority on this thread's own id has no memory effects.
            unsafe {
                libc::setpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t, 10);
            }
            runtime.block_on(async move {
                let listener = match TcpListener::from_std(listener) {
                    Ok(l) => l,
                    Err(e) => {
                        tracing::warn!("view: cannot serve: {e}");
                        return;
                    }
                };
                if let Some(bg) = background {
                    tokio::spawn(bg);
                }
                tokio::select! {
                    _ = accept_loop(listener, app, limits, accept_stats) => {}
                    _ = stopped => {}
                }
            });
        })?;
    Ok(Server {
        addr,
        stop: Some(stop),
        thread: Some(thread),
        stats,
    })
}

/// Accepts connections for ever, each served on a task of its own.
async fn accept_loop(
    listener: TcpListener,
    app: Router,
    limits: Limits,
    accept_stats: Arc<ServerStats>,
) {
    let connections = Arc::new(Semaphore::new(limits.max_connections));
    let registry: Registry = Arc::default();
    let origin = Instant::now();
    let mut next_id = 0u64;
    loop {
        let (tcp, _) = match listener.accept().await {
            Ok(c) => c,
            Err(e) => {
                // Out of descriptors and the like: wait a little rather than spin.
                tracing::warn!("view: accept failed: {e}");
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            }
        };
        let now_ms = origin.elapsed().as_millis() as u64;
        let permit = match connections.clone().try_acquire_owned() {
            Ok(p) => Some(p),
            // Every slot taken: the connection idle longest makes room, if it is idle.
            Err(_) if evict_idlest(&registry, now_ms, EVICT_IDLE) => {
                accept_stats.evicted.fetch_add(1, Ordering::Relaxed);
                tokio::time::timeout(
                    Duration::from_millis(500),
                    connections.clone().acquire_owned(),
                )
                .await
                .ok()
                .and_then(Result::ok)
            }
            Err(_) => None,
        };
        let Some(permit) = permit else {
            accept_stats
                .connections_refused
                .fetch_add(1, Ordering::Relaxed);
            drop(tcp);
            continue;
        };
        accept_stats.connections.fetch_add(1, Ordering::Relaxed);
        let _ = tcp.set_nodelay(true);
        let service = TowerToHyperService::new(app.clone());
        let stats = accept_stats.clone();
        let state = Arc::new(ConnState::default());
        state.last.store(now_ms, Ordering::Relaxed);
        let id = next_id;
        next_id += 1;
        registry
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(id, state.clone());
        let registry = registry.clone();
        tokio::spawn(async move {
            let io = TokioIo::new(Watchdog::new(tcp, limits.idle_timeout, state, origin));
            let served = hyper::server::conn::http1::Builder::new()
                .timer(TokioTimer::new())
                .header_read_timeout(limits.head_timeout)
                .max_buf_size(limits.max_head_bytes.max(8192))
                // The head's size is the bound: as many headers as fit in it.
                .max_headers(limits.max_head_bytes / 4)
                .serve_connection(io, service)
                .await;
            if let Err(e) = served {
                if is_idle(&e) {
                    stats.idle_closed.fetch_add(1, Ordering::Relaxed);
                }
            }
            registry
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .remove(&id);
            drop(permit);
        });
    }
}

/// True when a connection ended because the watchdog found it idle.
fn is_idle(e: &hyper::Error) -> bool {
    let mut source: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(s) = source {
        if let Some(io) = s.downcast_ref::<std::io::Error>() {
            return io.kind() == std::io::ErrorKind::TimedOut;
        }
        source = s.source();
    }
    false
}

fn with_type(body: impl IntoResponse, content_type: &'static str) -> Response {
    let mut r = body.into_response();
    let h = r.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    r
}

/// Shared text as a response body, without a copy: a large document (a replay of tens of
/// megabytes) is one allocation however many clients read it.
struct SharedText(Arc<str>);

impl AsRef<[u8]> for SharedText {
    fn as_ref(&self) -> &[u8] {
        self.0.as_bytes()
    }
}

fn json(text: Arc<str>) -> Response {
    let body = axum::body::Bytes::from_owner(SharedText(text));
    with_type(axum::body::Body::from(body), "application/json")
}

/// The page's Content-Security-Policy for `info` ([`super::map::content_security_policy`]).
fn csp(info: &RunInfo) -> anyhow::Result<HeaderValue> {
    let text = super::map::content_security_policy(info.tiles.as_deref());
    HeaderValue::from_str(&text)
        .map_err(|e| anyhow::anyhow!("Content-Security-Policy {text:?}: {e}"))
}

async fn page(State(s): State<AppState>) -> Response {
    let mut r = with_type(PAGE, "text/html; charset=utf-8");
    r.headers_mut()
        .insert(header::CONTENT_SECURITY_POLICY, s.csp.clone());
    r
}

/// The page's icon (a leader and two followers), so that a browser's request for one is
/// answered, not a console error on every load.
const ICON: &str = r##"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 16 16"><circle cx="8" cy="4" r="2.5" fill="#111"/><circle cx="4" cy="12" r="2.5" fill="#1f5fbf"/><circle cx="12" cy="12" r="2.5" fill="#1f5fbf"/></svg>"##;

async fn icon() -> Response {
    with_type(ICON, "image/svg+xml")
}

async fn not_found() -> Response {
    (StatusCode::NOT_FOUND, "not found: this server answers GET on /, /api/info, /api/snapshot, /api/history, /api/stream, /api/replay\n").into_response()
}

async fn info(State(s): State<AppState>) -> Response {
    json(s.info.clone())
}

async fn snapshot(State(s): State<AppState>) -> Response {
    if s.replay.is_some() {
        return (StatusCode::NOT_FOUND, "a replay has no live snapshot\n").into_response();
    }
    let latest = s.latest.borrow().clone();
    match latest {
        Some(j) => json(j),
        None => json("null".into()),
    }
}

async fn history(State(s): State<AppState>) -> Response {
    let mut cached = s.history_json.lock().unwrap_or_else(|e| e.into_inner());
    let now = Instant::now();
    match &*cached {
        Some((at, text)) if now.duration_since(*at) < HISTORY_REFRESH => json(text.clone()),
        _ => {
            let text: Arc<str> =
                serde_json::to_string(&*s.history.lock().unwrap_or_else(|e| e.into_inner()))
                    .unwrap_or_else(|_| "null".into())
                    .into();
            *cached = Some((now, text.clone()));
            json(text)
        }
    }
}

async fn replay(State(s): State<AppState>) -> Response {
    match &s.replay {
        Some(r) => json(r.clone()),
        None => (StatusCode::NOT_FOUND, "a live run has no replay\n").into_response(),
    }
}

async fn stream(State(s): State<AppState>) -> Response {
    if s.replay.is_some() {
        return (StatusCode::NOT_FOUND, "a replay has no stream\n").into_response();
    }
    let Ok(permit) = s.streams.clone().try_acquire_owned() else {
        s.stats.streams_refused.fetch_add(1, Ordering::Relaxed);
        let mut r = (
            StatusCode::SERVICE_UNAVAILABLE,
            "too many streams open; try again later\n",
        )
            .into_response();
        r.headers_mut()
            .insert(header::CONNECTION, HeaderValue::from_static("close"));
        r.headers_mut()
            .insert(header::RETRY_AFTER, HeaderValue::from_static("5"));
        return r;
    };
    let mut rx = s.latest.clone();
    rx.mark_changed();
    // (receiver, permit held for the stream's life, whether the end was sent)
    let events =
        futures_util::stream::unfold((rx, permit, false), |(mut rx, permit, ended)| async move {
            if ended {
                return None;
            }
            let ev = match rx.changed().await {
                Ok(()) => match rx.borrow_and_update().clone() {
                    Some(j) => Event::default().data(&*j),
                    None => Event::default().comment("waiting"),
                },
                Err(_) => {
                    // The run is over: the last snapshot went out before.
                    return Some((
                        Ok::<_, Infallible>(Event::default().event("end").data("end")),
                        (rx, permit, true),
                    ));
                }
            };
            Some((Ok(ev), (rx, permit, false)))
        });
    let mut r = Sse::new(events)
        .keep_alive(KeepAlive::new().interval(Duration::from_secs(1)))
        .into_response();
    r.headers_mut()
        .insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    r
}

/// A connection that closes itself when no byte moved either way for `idle`: an idle
/// keep-alive, or a client that stopped reading while the server has more to write.
/// The accept loop may also close it to make room ([`EVICT_IDLE`]).
struct Watchdog {
    inner: TcpStream,
    idle: Duration,
    deadline: Pin<Box<Sleep>>,
    state: Arc<ConnState>,
    origin: Instant,
}

impl Watchdog {
    fn new(inner: TcpStream, idle: Duration, state: Arc<ConnState>, origin: Instant) -> Self {
        Self {
            inner,
            idle,
            deadline: Box::pin(tokio::time::sleep(idle)),
            state,
            origin,
        }
    }

    fn moved(&mut self) {
        let now = Instant::now();
        self.deadline.as_mut().reset(now + self.idle);
        self.state.last.store(
            now.duration_since(self.origin).as_millis() as u64,
            Ordering::Relaxed,
        );
    }

    /// Pending I/O: still pending, or an error once the connection has been idle too long
    /// or was chosen to make room.
    fn pending<T>(&mut self, cx: &mut Context<'_>) -> Poll<std::io::Result<T>> {
        self.state.waker.register(cx.waker());
        if self.state.evict.load(Ordering::Relaxed) {
            return Poll::Ready(Err(std::io::Error::new(
                std::io::ErrorKind::TimedOut,
                "connection closed to make room",
            )));
        }
        match self.deadline.as_mut().poll(cx) {
            Poll::Ready(()) => Poll::Ready(Err(std::io::Error::new(
                std::io::ErrorKind::TimedOut,
                "connection idle",
            ))),
            Poll::Pending => Poll::Pending,
        }
    }

    /// The inner stream's answer to a write: bytes written count as activity, pending
    /// waits under the watchdog.
    fn wrote(
        &mut self,
        cx: &mut Context<'_>,
        poll: Poll<std::io::Result<usize>>,
    ) -> Poll<std::io::Result<usize>> {
        match poll {
            Poll::Ready(r) => {
                if matches!(r, Ok(n) if n > 0) {
                    self.moved();
                }
                Poll::Ready(r)
            }
            Poll::Pending => self.pending(cx),
        }
    }
}

impl AsyncRead for Watchdog {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        let this = self.get_mut();
        let before = buf.filled().len();
        match Pin::new(&mut this.inner).poll_read(cx, buf) {
            Poll::Ready(r) => {
                if buf.filled().len() > before {
                    this.moved();
                }
                Poll::Ready(r)
            }
            Poll::Pending => this.pending(cx),
        }
    }
}

impl AsyncWrite for Watchdog {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<std::io::Result<usize>> {
        let this = self.get_mut();
        let poll = Pin::new(&mut this.inner).poll_write(cx, buf);
        this.wrote(cx, poll)
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[std::io::IoSlice<'_>],
    ) -> Poll<std::io::Result<usize>> {
        let this = self.get_mut();
        let poll = Pin::new(&mut this.inner).poll_write_vectored(cx, bufs);
        this.wrote(cx, poll)
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        let this = self.get_mut();
        match Pin::new(&mut this.inner).poll_flush(cx) {
            Poll::Ready(r) => Poll::Ready(r),
            Poll::Pending => this.pending(cx),
        }
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        let this = self.get_mut();
        match Pin::new(&mut this.inner).poll_shutdown(cx) {
            Poll::Ready(r) => Poll::Ready(r),
            Poll::Pending => this.pending(cx),
        }
    }
}
