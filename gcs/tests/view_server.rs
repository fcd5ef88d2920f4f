//! The live view's server against bad clients, with short limits so each bound shows within a
//! second or two: streams beyond the limit get 503, a client that stops reading is cut off
//! and its slot freed, a request head that never completes or is too large is refused, and
//! publishing never waits for any of them. Plain TCP on 127.0.0.1, every wait bounded.

use gcs::view::server::{serve_live, serve_replay, Limits, Server};
use gcs::view::{LiveView, RunInfo, Snapshot, VehicleView};
use std::io::{Read, Write};
use std::net::TcpStream;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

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

fn connect(server: &Server) -> TcpStream {
    let s = TcpStream::connect(server.addr()).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    s
}

fn get(path: &str) -> Vec<u8> {
    format!("GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n").into_bytes()
}

/// True once `read` on `s` ends (EOF or error) within `timeout`.
fn closed_within(s: &mut TcpStream, timeout: Duration) -> bool {
    let start = Instant::now();
    let mut buf = vec![0u8; 64 * 1024];
    while start.elapsed() < timeout {
        match s.read(&mut buf) {
            Ok(0) | Err(_) => return true,
            Ok(_) => {}
        }
    }
    false
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streams_are_bounded_and_a_client_that_stops_reading_is_cut_off() {
    let live = LiveView::new(info());
    let server = serve_live(
        "127.0.0.1:0".parse().unwrap(),
        live.info(),
        live.subscribe(),
        limits(),
    )
    .await
    .unwrap();
    live.send(big_snapshot(1));
    let addr_server = &server;
    // Two clients take both stream slots and never read.
    let stalled: Vec<TcpStream> = (0..2)
        .map(|_| {
            let mut s = connect(addr_server);
            s.write_all(&get("/api/stream")).unwrap();
            s
        })
        .collect();
    tokio::time::sleep(Duration::from_millis(100)).await;
    let third = tokio::task::spawn_blocking({
        let addr = server.addr();
        move || {
            let mut s = TcpStream::connect(addr).unwrap();
            s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
            s.write_all(&get("/api/stream")).unwrap();
            let mut buf = [0u8; 256];
            let n = s.read(&mut buf).unwrap();
            String::from_utf8_lossy(&buf[..n]).into_owned()
        }
    })
    .await
    .unwrap();
    assert!(third.starts_with("HTTP/1.1 503"), "{third}");
    assert_eq!(server.stats().streams_refused.load(Ordering::Relaxed), 1);
    // Publishing 40 kB snapshots at 200 Hz while both stall: never waits for them. A publish
    // that waited on a stalled client would wait for its cut-off (the 800 ms idle timeout);
    // the bound is far below that and far above what a loaded machine's scheduler adds to a
    // swap.
    let mut worst = Duration::ZERO;
    for seq in 2..400 {
        let start = Instant::now();
        live.send(big_snapshot(seq));
        worst = worst.max(start.elapsed());
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    assert!(
        worst < Duration::from_millis(200),
        "a publish took {worst:?}"
    );
    // By now both stalled clients moved nothing for longer than the idle timeout: cut off, their
    // slots free again.
    let deadline = Instant::now() + Duration::from_secs(5);
    while server.stats().idle_closed.load(Ordering::Relaxed) < 2 {
        assert!(
            Instant::now() < deadline,
            "the stalled streams were not cut off"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    drop(stalled);
    let fresh = tokio::task::spawn_blocking({
        let addr = server.addr();
        move || {
            let mut s = TcpStream::connect(addr).unwrap();
            s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
            s.write_all(&get("/api/stream")).unwrap();
            let mut got = Vec::new();
            let mut buf = [0u8; 4096];
            while !String::from_utf8_lossy(&got).contains("\ndata: {") {
                let n = s.read(&mut buf).unwrap();
                assert!(n > 0, "stream closed");
                got.extend_from_slice(&buf[..n]);
            }
            String::from_utf8_lossy(&got).into_owned()
        }
    })
    .await
    .unwrap();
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
    let server = serve_live(
        "127.0.0.1:0".parse().unwrap(),
        live.info(),
        live.subscribe(),
        limits(),
    )
    .await
    .unwrap();
    let addr = server.addr();
    tokio::task::spawn_blocking(move || {
        let server = ServerAddr(addr);
        // Garbage is not HTTP.
        let st = server.status(b"\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03garbage\r\n\r\n");
        assert!(st.starts_with("HTTP/1.1 400"), "{st:?}");
        // A head larger than the limit.
        let mut huge = b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Big: ".to_vec();
        huge.extend(std::iter::repeat_n(b'a', 64 * 1024));
        huge.extend_from_slice(b"\r\n\r\n");
        let st = server.status(&huge);
        assert!(st.starts_with("HTTP/1.1 431"), "{st:?}");
        // Many small headers within the size limit are served (1.3 KB, 150 headers).
        let mut many = b"GET /api/info HTTP/1.1\r\nHost: 127.0.0.1\r\n".to_vec();
        for i in 0..150 {
            many.extend_from_slice(format!("X-{i}: a\r\n").as_bytes());
        }
        many.extend_from_slice(b"Connection: close\r\n\r\n");
        let st = server.status(&many);
        assert!(
            st.starts_with("HTTP/1.1 200"),
            "{} bytes: {st:?}",
            many.len()
        );
        // Read-only: anything but GET and HEAD is refused, bodies and all.
        let st = server.status(
            b"POST /api/info HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 5\r\n\r\nhello",
        );
        assert!(st.starts_with("HTTP/1.1 405"), "{st:?}");
        let st = server.status(b"PUT / HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 0\r\n\r\n");
        assert!(st.starts_with("HTTP/1.1 405"), "{st:?}");
        let st = server.status(&get("/no/such/thing"));
        assert!(st.starts_with("HTTP/1.1 404"), "{st:?}");
        // A page whose own name was rebound to 127.0.0.1 sends its name: refused. The
        // loopback names, with this port or none, are served.
        for host in [
            "evil.example",
            "evil.example:80",
            "127.0.0.1.evil.example",
            "127.0.0.1:1",
        ] {
            let req =
                format!("GET /api/info HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n");
            let st = server.status(req.as_bytes());
            assert!(st.starts_with("HTTP/1.1 403"), "{host}: {st:?}");
        }
        let st = server.status(b"GET /api/info HTTP/1.1\r\nConnection: close\r\n\r\n");
        assert!(st.starts_with("HTTP/1.1 403"), "no Host: {st:?}");
        for host in [
            "localhost".to_string(),
            format!("localhost:{}", addr.port()),
            format!("127.0.0.1:{}", addr.port()),
        ] {
            let req =
                format!("GET /api/info HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n");
            let st = server.status(req.as_bytes());
            assert!(st.starts_with("HTTP/1.1 200"), "{host}: {st:?}");
        }
        // A head that never completes is closed after the head timeout.
        let mut slow = TcpStream::connect(addr).unwrap();
        slow.set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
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
        let held: Vec<TcpStream> = (0..16).map(|_| TcpStream::connect(addr).unwrap()).collect();
        std::thread::sleep(Duration::from_millis(100));
        let mut extra = TcpStream::connect(addr).unwrap();
        extra
            .set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        let _ = extra.write_all(&get("/api/info"));
        assert!(closed_within(&mut extra, Duration::from_secs(2)));
        drop(held);
        std::thread::sleep(Duration::from_millis(100));
        let st = server.status(&get("/api/info"));
        assert!(st.starts_with("HTTP/1.1 200"), "{st:?}");
        let st = server.status(&get("/"));
        assert!(st.starts_with("HTTP/1.1 200"), "{st:?}");
    })
    .await
    .unwrap();
    assert!(server.stats().connections_refused.load(Ordering::Relaxed) >= 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_stream_ends_after_the_last_snapshot_and_a_replay_has_none() {
    let live = LiveView::new(info());
    let server = serve_live(
        "127.0.0.1:0".parse().unwrap(),
        live.info(),
        live.subscribe(),
        Limits::default(),
    )
    .await
    .unwrap();
    live.send(Snapshot {
        seq: 7,
        t: Some(1.0),
        finished: true,
        ..Snapshot::default()
    });
    tokio::time::sleep(Duration::from_millis(50)).await;
    let addr = server.addr();
    let reader = tokio::task::spawn_blocking(move || {
        let mut s = TcpStream::connect(addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        s.write_all(&get("/api/stream")).unwrap();
        let mut got = Vec::new();
        let mut buf = [0u8; 4096];
        loop {
            match s.read(&mut buf) {
                Ok(0) | Err(_) => break,
                Ok(n) => got.extend_from_slice(&buf[..n]),
            }
        }
        String::from_utf8_lossy(&got).into_owned()
    });
    tokio::time::sleep(Duration::from_millis(200)).await;
    // The run is over: the publisher goes.
    drop(live);
    let got = reader.await.unwrap();
    assert!(got.contains("\"seq\":7"), "{got}");
    assert!(got.contains("\"finished\":true"), "{got}");
    assert!(got.contains("event: end"), "{got}");

    let replay = serve_replay(
        "127.0.0.1:0".parse().unwrap(),
        &info(),
        "{\"runs\":[]}".into(),
        Limits::default(),
    )
    .await
    .unwrap();
    let addr = replay.addr();
    tokio::task::spawn_blocking(move || {
        let server = ServerAddr(addr);
        assert!(server
            .status(&get("/api/replay"))
            .starts_with("HTTP/1.1 200"));
        assert!(server
            .status(&get("/api/stream"))
            .starts_with("HTTP/1.1 404"));
    })
    .await
    .unwrap();
}

struct ServerAddr(std::net::SocketAddr);

impl ServerAddr {
    fn status(&self, request: &[u8]) -> String {
        let mut s = TcpStream::connect(self.0).expect("connect");
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let _ = s.write_all(request);
        let mut buf = vec![0u8; 512];
        let n = s.read(&mut buf).unwrap_or(0);
        String::from_utf8_lossy(&buf[..n])
            .lines()
            .next()
            .unwrap_or("")
            .to_string()
    }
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
    let server = serve_live(
        "127.0.0.1:0".parse().unwrap(),
        live.info(),
        live.subscribe(),
        Limits::default(),
    )
    .await
    .unwrap();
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
    let server = serve_replay(
        "127.0.0.1:0".parse().unwrap(),
        &info(),
        doc,
        Limits {
            max_connections: 128,
            ..Limits::default()
        },
    )
    .await
    .unwrap();
    let addr = server.addr();
    let before = resident();
    let clients = tokio::task::spawn_blocking(move || {
        let mut clients = Vec::new();
        for _ in 0..100 {
            let mut s = TcpStream::connect(addr).unwrap();
            s.write_all(&get("/api/replay")).unwrap();
            clients.push(s);
        }
        // Every one of them answered (its head and the first of the body), none read further.
        for s in &mut clients {
            s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
            let mut head = [0u8; 64];
            let n = s.read(&mut head).unwrap();
            assert!(head[..n].starts_with(b"HTTP/1.1 200"));
        }
        std::thread::sleep(Duration::from_millis(500));
        clients
    })
    .await
    .unwrap();
    let grown = resident().saturating_sub(before);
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
    let server = serve_live(
        "127.0.0.1:0".parse().unwrap(),
        live.info(),
        live.subscribe(),
        Limits {
            head_timeout: Duration::from_secs(5),
            idle_timeout: Duration::from_secs(15),
            ..limits()
        },
    )
    .await
    .unwrap();
    let addr = server.addr();
    tokio::task::spawn_blocking(move || {
        // Every slot held by a keep-alive that asked once and then went quiet.
        let idle: Vec<TcpStream> = (0..16)
            .map(|_| {
                let mut s = TcpStream::connect(addr).unwrap();
                s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
                s.write_all(b"GET /api/info HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
                    .unwrap();
                let mut buf = [0u8; 4096];
                let n = s.read(&mut buf).unwrap();
                assert!(buf[..n].starts_with(b"HTTP/1.1 200"));
                s
            })
            .collect();
        std::thread::sleep(Duration::from_millis(1300));
        // A new client is served: the one idle longest made room.
        for _ in 0..3 {
            let st = ServerAddr(addr).status(&get("/api/info"));
            assert!(st.starts_with("HTTP/1.1 200"), "{st:?}");
        }
        drop(idle);
    })
    .await
    .unwrap();
    assert!(server.stats().evicted.load(Ordering::Relaxed) >= 1);
}
