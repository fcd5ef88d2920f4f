//! The live view's server against bad clients, with short limits so each bound shows within a
//! second or two: streams beyond the limit get 503, a client that stops reading is cut off
//! and its slot freed, a request head that never completes or is too large is refused, and
//! publishing never waits for any of them. Plain TCP on 127.0.0.1, every wait bounded.

use gcs::view::server::{serve_live, serve_replay, Limits, Server, EVICT_IDLE};
use gcs::view::{LiveView, RunInfo, Snapshot, VehicleView};
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};
use tokio::task::block_in_place;

fn info() -> RunInfo {
    RunInfo::live(&station::Scenario::paper(), station::PredictorKind::Robust)
}

/// A snapshot of 100 followers, about 40 kB of JSON.
fn big_snapshot(seq: u64) -> Snapshot {
    let v = |i: u8| VehicleView {
        sysid: i,
        role: format!("follower{i}"),
        link: "up".into(),
        mode: "tracking".into(),
        note: String::new(),
        rtt_ms: Some(400.123456),
        rate: 220.0,
        received: 12345,
        drops: 0,
        lag_ms: 1.0,
        pos: Some([1.234567, 2.345678]),
        slot: Some([1.2, 2.3]),
        target: Some([1.2, 2.3]),
        formation_error: Some(0.0123456789),
        formation_rms: Some(0.0234567891),
        samples: 1000,
    };
    Snapshot {
        seq,
        t: Some(seq as f64 * 0.05),
        vehicles: (1..=101).map(v).collect(),
        ..Snapshot::default()
    }
}

fn limits() -> Limits {
    Limits {
        max_connections: 16,
        max_streams: 2,
        max_head_bytes: 8192,
        head_timeout: Duration::from_millis(500),
        idle_timeout: Duration::from_millis(800),
        history: 100,
    }
}

/// The live view of `live` served on a free port of 127.0.0.1.
async fn live_server(live: &LiveView, limits: Limits) -> Server {
    serve_live(local(), live.info(), live.subscribe(), limits)
        .await
        .unwrap()
}

/// The replay `doc` served on a free port of 127.0.0.1.
async fn replay_server(doc: String, limits: Limits) -> Server {
    serve_replay(local(), &info(), doc, limits).await.unwrap()
}

fn local() -> SocketAddr {
    "127.0.0.1:0".parse().unwrap()
}

/// A connection to `addr` whose reads give up after 5 s.
fn connect(addr: SocketAddr) -> TcpStream {
    let s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    s
}

fn get(path: &str) -> Vec<u8> {
    format!("GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n").into_bytes()
}

/// `GET /api/info` naming `host` as the server.
fn get_info_for(host: &str) -> Vec<u8> {
    format!("GET /api/info HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n").into_bytes()
}

/// A connection to `addr` that has asked for the event stream.
fn open_stream(addr: SocketAddr) -> TcpStream {
    let mut s = connect(addr);
    s.write_all(&get("/api/stream")).unwrap();
    s
}

/// What `s` gives until it has given `what` (panics if it closes first).
fn read_until(s: &mut TcpStream, what: &str) -> String {
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    while !String::from_utf8_lossy(&got).contains(what) {
        let n = s.read(&mut buf).unwrap();
        assert!(n > 0, "stream closed before {what:?}");
        got.extend_from_slice(&buf[..n]);
    }
    String::from_utf8_lossy(&got).into_owned()
}

/// What `s` gives until it ends (EOF, an error or 5 s without a byte).
fn read_to_close(s: &mut TcpStream) -> String {
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        match s.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => got.extend_from_slice(&buf[..n]),
        }
    }
    String::from_utf8_lossy(&got).into_owned()
}

/// The status line of the answer waiting on `s`, peeked, not read: `s` still has read
/// nothing. Waits up to 5 s for it.
fn peek_status(s: &TcpStream) -> String {
    let mut buf = [0u8; 64];
    let mut got = String::new();
    wait_until(
        "an answer's status line arrived",
        Duration::from_secs(5),
        || {
            let n = s.peek(&mut buf).unwrap_or(0);
            got = String::from_utf8_lossy(&buf[..n]).into_owned();
            got.contains("\r\n")
        },
    );
    got.lines().next().unwrap_or("").to_string()
}

/// Polls `done` every 10 ms until it holds; panics, saying `what` did not happen, after
/// `timeout`.
fn wait_until(what: &str, timeout: Duration, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !done() {
        assert!(
            Instant::now() < deadline,
            "gave up after {timeout:?} waiting until {what}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// True once `s` is closed (EOF or a connection error) within `timeout`. A read that merely
/// times out is not a close: reads wait 100 ms at a time until `timeout`.
fn closed_within(s: &mut TcpStream, timeout: Duration) -> bool {
    s.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let start = Instant::now();
    let mut buf = vec![0u8; 64 * 1024];
    while start.elapsed() < timeout {
        match s.read(&mut buf) {
            Ok(0) => return true,
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
            Err(_) => return true,
            Ok(_) => {}
        }
    }
    false
}

/// A client of the server at an address, one request a connection.
struct ServerAddr(SocketAddr);

impl ServerAddr {
    /// The status line of the answer to `request` ("" if the connection closed first).
    fn status(&self, request: &[u8]) -> String {
        let mut s = connect(self.0);
        let _ = s.write_all(request);
        let mut buf = vec![0u8; 512];
        let n = s.read(&mut buf).unwrap_or(0);
        String::from_utf8_lossy(&buf[..n])
            .lines()
            .next()
            .unwrap_or("")
            .to_string()
    }

    /// Asserts that `request` (described by `what`) is answered with `code`.
    #[track_caller]
    fn assert_status(&self, request: &[u8], code: u16, what: &str) {
        let st = self.status(request);
        assert!(
            st.starts_with(&format!("HTTP/1.1 {code}")),
            "{what}: {st:?}"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streams_are_bounded_and_a_client_that_stops_reading_is_cut_off() {
    let live = LiveView::new(info());
    let server = live_server(&live, limits()).await;
    live.send(big_snapshot(1));
    // Two clients take both stream slots and never read: each holds its slot once its
    // answer is waiting for it (peeked, not read).
    let stalled: Vec<TcpStream> = (0..2).map(|_| open_stream(server.addr())).collect();
    block_in_place(|| {
        for s in &stalled {
            let st = peek_status(s);
            assert!(st.starts_with("HTTP/1.1 200"), "{st:?}");
        }
    });
    let third = block_in_place(|| {
        let mut s = open_stream(server.addr());
        let mut buf = [0u8; 256];
        let n = s.read(&mut buf).unwrap();
        String::from_utf8_lossy(&buf[..n]).into_owned()
    });
    assert!(third.starts_with("HTTP/1.1 503"), "{third}");
    assert_eq!(server.stats().streams_refused.load(Ordering::Relaxed), 1);
    // Publishing 40 kB snapshots at 200 Hz (the sleep paces the publisher; it waits for
    // nothing) while both stall: never waits for them. A publish that waited on a stalled
    // client would wait for its cut-off, the 800 ms idle timeout. The bound is half of that:
    // it still tells the two apart, and leaves a loaded machine's scheduler hundreds of
    // milliseconds to preempt a publish that does not wait.
    let idle_timeout = limits().idle_timeout;
    let mut worst = Duration::ZERO;
    for seq in 2..400 {
        let start = Instant::now();
        live.send(big_snapshot(seq));
        worst = worst.max(start.elapsed());
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    assert!(worst < idle_timeout / 2, "a publish took {worst:?}");
    // Both stalled clients moved nothing for longer than the idle timeout: cut off, their
    // slots free again.
    block_in_place(|| {
        wait_until(
            "the stalled streams were cut off",
            Duration::from_secs(5),
            || server.stats().idle_closed.load(Ordering::Relaxed) >= 2,
        )
    });
    drop(stalled);
    let fresh = block_in_place(|| read_until(&mut open_stream(server.addr()), "\ndata: {"));
    assert!(fresh.starts_with("HTTP/1.1 200"), "{fresh}");
    assert!(fresh.contains("text/event-stream"), "{fresh}");
    assert!(
        fresh.contains("\"seq\":399"),
        "the stream starts at the latest snapshot"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_requests_get_clear_answers_and_the_server_keeps_serving() {
    let live = LiveView::new(info());
    let server = live_server(&live, limits()).await;
    let addr = server.addr();
    let stats = server.stats();
    block_in_place(|| {
        let server = ServerAddr(addr);
        // Garbage is not HTTP.
        server.assert_status(
            b"\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03garbage\r\n\r\n",
            400,
            "garbage",
        );
        // A head larger than the limit.
        let mut huge = b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Big: ".to_vec();
        huge.extend(std::iter::repeat_n(b'a', 64 * 1024));
        huge.extend_from_slice(b"\r\n\r\n");
        server.assert_status(&huge, 431, "a 64 kB header");
        // Many small headers within the size limit are served (1.3 KB, 150 headers).
        let mut many = b"GET /api/info HTTP/1.1\r\nHost: 127.0.0.1\r\n".to_vec();
        for i in 0..150 {
            many.extend_from_slice(format!("X-{i}: a\r\n").as_bytes());
        }
        many.extend_from_slice(b"Connection: close\r\n\r\n");
        server.assert_status(&many, 200, &format!("{} bytes", many.len()));
        // Read-only: anything but GET and HEAD is refused, bodies and all.
        server.assert_status(
            b"POST /api/info HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 5\r\n\r\nhello",
            405,
            "POST",
        );
        server.assert_status(
            b"PUT / HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 0\r\n\r\n",
            405,
            "PUT",
        );
        server.assert_status(&get("/no/such/thing"), 404, "/no/such/thing");
        // A page whose own name was rebound to 127.0.0.1 sends its name: refused. The
        // loopback names, with this port or none, are served.
        for host in [
            "evil.example",
            "evil.example:80",
            "127.0.0.1.evil.example",
            "127.0.0.1:1",
        ] {
            server.assert_status(&get_info_for(host), 403, host);
        }
        server.assert_status(
            b"GET /api/info HTTP/1.1\r\nConnection: close\r\n\r\n",
            403,
            "no Host",
        );
        for host in [
            "localhost".to_string(),
            format!("localhost:{}", addr.port()),
            format!("127.0.0.1:{}", addr.port()),
        ] {
            server.assert_status(&get_info_for(&host), 200, &host);
        }
        // A head that never completes is closed after the head timeout (0.5 s; the 3 s
        // bound leaves a loaded machine room, and is still short of the 5 s wait).
        let mut slow = connect(addr);
        slow.write_all(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n")
            .unwrap();
        let start = Instant::now();
        assert!(closed_within(&mut slow, Duration::from_secs(5)));
        assert!(
            start.elapsed() < Duration::from_secs(3),
            "{:?}",
            start.elapsed()
        );
        // More connections than the limit: the extra ones are closed at once, and once they go
        // the server answers again.
        let accepted = stats.connections.load(Ordering::Relaxed);
        let held: Vec<TcpStream> = (0..16).map(|_| connect(addr)).collect();
        wait_until(
            "the server took all 16 connections",
            Duration::from_secs(5),
            || stats.connections.load(Ordering::Relaxed) - accepted >= 16,
        );
        let refused = stats.connections_refused.load(Ordering::Relaxed);
        let mut extra = connect(addr);
        let _ = extra.write_all(&get("/api/info"));
        assert!(closed_within(&mut extra, Duration::from_secs(2)));
        assert!(
            stats.connections_refused.load(Ordering::Relaxed) > refused,
            "the extra connection was not refused"
        );
        drop(held);
        // The server notices the held ones went as it gets to them: asked until it answers.
        let mut st = String::new();
        wait_until(
            "the server answered again once the held connections went",
            Duration::from_secs(5),
            || {
                st = server.status(&get("/api/info"));
                st.starts_with("HTTP/1.1 200")
            },
        );
        server.assert_status(&get("/"), 200, "/");
    });
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_stream_ends_after_the_last_snapshot_and_a_replay_has_none() {
    let live = LiveView::new(info());
    let server = live_server(&live, Limits::default()).await;
    live.send(Snapshot {
        seq: 7,
        t: Some(1.0),
        finished: true,
        ..Snapshot::default()
    });
    let mut s = open_stream(server.addr());
    // A client that has the run's last snapshot while the run is still on...
    let mut got = block_in_place(|| read_until(&mut s, "\"seq\":7"));
    // ...and then the run is over: the publisher goes.
    drop(live);
    got += &block_in_place(|| read_to_close(&mut s));
    assert!(got.contains("\"seq\":7"), "{got}");
    assert!(got.contains("\"finished\":true"), "{got}");
    assert!(got.contains("event: end"), "{got}");

    let replay = replay_server("{\"runs\":[]}".into(), Limits::default()).await;
    block_in_place(|| {
        let server = ServerAddr(replay.addr());
        server.assert_status(&get("/api/replay"), 200, "a replay's run");
        server.assert_status(&get("/api/stream"), 404, "a replay's stream");
    });
}

/// Headless Chromium's DOM of `url` (None when it is not installed outside CI).
fn chromium_dom(url: &str, dir: &std::path::Path) -> Option<String> {
    let found = std::process::Command::new("sh")
        .args(["-c", "command -v chromium"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !found {
        assert!(
            std::env::var_os("CI").is_none(),
            "chromium is not installed (.ci/run installs it)"
        );
        eprintln!("chromium not installed: skipping");
        return None;
    }
    std::fs::create_dir_all(dir).unwrap();
    let out = dir.join("dom.html");
    let mut child = std::process::Command::new("chromium")
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--virtual-time-budget=3000",
            "--dump-dom",
        ])
        .arg(format!("--user-data-dir={}", dir.join("profile").display()))
        .arg(url)
        .stdin(std::process::Stdio::null())
        .stdout(std::fs::File::create(&out).unwrap())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("chromium");
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("chromium did not finish");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Some(std::fs::read_to_string(&out).unwrap())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_live_page_keeps_up_with_a_hundred_followers() {
    let live = LiveView::new(info());
    let server = live_server(&live, Limits::default()).await;
    let publisher = live.clone();
    let publishing = tokio::spawn(async move {
        for seq in 1.. {
            let mut s = big_snapshot(seq);
            s.vehicles[0].role = "leader".into();
            for v in &mut s.vehicles {
                let a = seq as f64 * 0.01 + f64::from(v.sysid);
                v.pos = Some([a.cos() * 3.0, a.sin() * 3.0]);
            }
            publisher.send(s);
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    });
    let url = format!("{}?frames=40", server.url());
    let dir = std::env::temp_dir().join(format!("gcs-view-hundred-{}", std::process::id()));
    let dom = tokio::task::spawn_blocking(move || chromium_dom(&url, &dir))
        .await
        .unwrap();
    publishing.abort();
    let Some(dom) = dom else { return };
    assert_eq!(dom.matches("<tr class=\"veh\"").count(), 101);
    assert!(
        dom.contains("data-frames=\"40\""),
        "the page took 40 updates"
    );
    assert!(dom.contains("data-role=\"follower100\""));
    assert!(dom.contains("data-formation-error=\"0.0123456789\""));
}

/// This process's resident memory [bytes].
fn resident() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let kb: u64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("VmRSS");
    kb * 1024
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_crowd_of_clients_that_never_read_a_large_replay_shares_one_copy() {
    // A 24 MB replay, 100 clients that ask for it and read nothing: a copy each would be
    // 2.4 GB; shared, the server holds the one document and what the sockets buffer.
    let doc = format!("[{}0]", "1234567,".repeat(3 << 20));
    let size = doc.len() as u64;
    let server = replay_server(
        doc,
        Limits {
            max_connections: 128,
            ..Limits::default()
        },
    )
    .await;
    let before = resident();
    let (clients, grown) = block_in_place(|| {
        let mut clients: Vec<TcpStream> = (0..100)
            .map(|_| {
                let mut s = connect(server.addr());
                s.write_all(&get("/api/replay")).unwrap();
                s
            })
            .collect();
        // Every one of them answered (its head and the first of the body), none read further.
        for s in &mut clients {
            let mut head = [0u8; 64];
            let n = s.read(&mut head).unwrap();
            assert!(head[..n].starts_with(b"HTTP/1.1 200"));
        }
        // Not a wait for an event: half a second of the server writing to clients that do
        // not read, over which the process's growth is sampled; a copy made per client as
        // its body goes out would show in the peak.
        let window = Instant::now();
        let mut grown = 0;
        loop {
            grown = grown.max(resident().saturating_sub(before));
            if window.elapsed() >= Duration::from_millis(500) {
                break (clients, grown);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    });
    println!(
        "100 clients of a {:.1} MB replay: the process grew {:.1} MB",
        size as f64 / 1e6,
        grown as f64 / 1e6
    );
    assert!(
        grown < 4 * size,
        "grew {grown} bytes for a {size}-byte replay: copied per client"
    );
    drop(clients);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_keep_alives_cannot_lock_a_new_client_out() {
    let live = LiveView::new(info());
    // Idle keep-alives closed only after 5 s (the head timeout) or 15 s, as by default: the
    // slots stay taken unless someone makes room.
    let server = live_server(
        &live,
        Limits {
            head_timeout: Duration::from_secs(5),
            idle_timeout: Duration::from_secs(15),
            ..limits()
        },
    )
    .await;
    let addr = server.addr();
    block_in_place(|| {
        // Every slot held by a keep-alive that asked once and then went quiet.
        let idle: Vec<TcpStream> = (0..16)
            .map(|_| {
                let mut s = connect(addr);
                s.write_all(b"GET /api/info HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
                    .unwrap();
                let mut buf = [0u8; 4096];
                let n = s.read(&mut buf).unwrap();
                assert!(buf[..n].starts_with(b"HTTP/1.1 200"));
                s
            })
            .collect();
        // The condition is a span of time: every one of them idle for EVICT_IDLE, by the
        // server's clock from its last write, which came before each answer was read here.
        // So this sleep cannot end too early however loaded the machine is.
        std::thread::sleep(EVICT_IDLE + Duration::from_millis(300));
        // A new client is served: the one idle longest made room.
        for i in 0..3 {
            ServerAddr(addr).assert_status(&get("/api/info"), 200, &format!("client {i}"));
        }
        drop(idle);
    });
    assert!(server.stats().evicted.load(Ordering::Relaxed) >= 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_names_its_icon_and_the_icon_is_served() {
    let live = LiveView::new(info());
    let server = live_server(&live, limits()).await;
    let addr = server.addr();
    block_in_place(|| {
        let answer = |path: &str| {
            let mut s = connect(addr);
            s.write_all(&get(path)).unwrap();
            read_to_close(&mut s)
        };
        let page = answer("/");
        assert!(
            page.contains(r#"<link rel="icon" href="/favicon.svg" type="image/svg+xml">"#),
            "{page}"
        );
        // The page's own icon, and the one a browser asks for by default: neither is a 404.
        for path in ["/favicon.svg", "/favicon.ico"] {
            let a = answer(path);
            assert!(a.starts_with("HTTP/1.1 200"), "{path}: {a}");
            assert!(
                a.to_ascii_lowercase()
                    .contains("content-type: image/svg+xml"),
                "{path}: {a}"
            );
            assert!(
                a.contains("<svg ") && a.trim_end().ends_with("</svg>"),
                "{path}: {a}"
            );
        }
    });
}
