//! The web view against a real browser: headless Chromium (Debian's `chromium`, installed by
//! `.ci/run`) loads the live page during a real `gcs up` run and the replay page of finished
//! runs (`gcs up`, `gcs simulate`, `gcs simulate --network`), and the DOM must show every
//! vehicle with the formation error the ground station itself wrote (its CSV and
//! `summary.json`) within 10 %. Screenshots go to `target/view-artifacts/`. Also: a flood of
//! bad clients during a run leaves the run's loop on time and the server answering.

mod common;

use common::*;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// The browser, or `None` (the test is then skipped, except in CI, where it must be there).
fn chromium() -> Option<PathBuf> {
    for name in ["chromium", "chromium-browser"] {
        if let Ok(out) = Command::new("sh")
            .args(["-c", &format!("command -v {name}")])
            .output()
        {
            let p = String::from_utf8_lossy(&out.stdout).trim().to_string();
            if out.status.success() && !p.is_empty() {
                return Some(PathBuf::from(p));
            }
        }
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "chromium is not installed (.ci/run installs it with apt-get)"
    );
    eprintln!("chromium not installed: skipping");
    None
}

/// Runs headless Chromium on `url` with `args` (`--dump-dom`, `--screenshot=...`), a profile
/// of its own, killed after `timeout`. Returns its stdout.
fn browse(
    browser: &Path,
    scratch_dir: &Path,
    url: &str,
    args: &[&str],
    timeout: Duration,
) -> String {
    static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let profile = scratch_dir.join(format!("chromium-profile-{n}"));
    let mut cmd = Command::new(browser);
    cmd.args([
        "--headless",
        // Root (CI) has no user namespace sandbox.
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--no-first-run",
        "--hide-scrollbars",
        // The page's script runs until its updates are in (it closes its stream after
        // `?frames=N` updates or at the end of the run), then this much more virtual time.
        "--virtual-time-budget=3000",
    ])
    .arg(format!("--user-data-dir={}", profile.display()))
    .args(args)
    .arg(url);
    // Into files, not pipes: a large DOM would fill a pipe read only at the end.
    let (stdout, stderr) = (
        scratch_dir.join(format!("chromium-{n}.out")),
        scratch_dir.join(format!("chromium-{n}.err")),
    );
    let mut child = cmd
        .stdin(std::process::Stdio::null())
        .stdout(std::fs::File::create(&stdout).unwrap())
        .stderr(std::fs::File::create(&stderr).unwrap())
        .spawn()
        .expect("starting chromium");
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().expect("try_wait") {
            break s;
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            let _ = child.wait();
            panic!("chromium on {url} did not finish within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(
        status.success(),
        "chromium failed on {url}: {}",
        std::fs::read_to_string(&stderr).unwrap_or_default()
    );
    std::fs::read_to_string(&stdout).unwrap_or_default()
}

/// The page's DOM once its script has run (`--dump-dom`), within a minute.
fn dump_dom(browser: &Path, scratch_dir: &Path, url: &str) -> String {
    browse(
        browser,
        scratch_dir,
        url,
        &["--dump-dom"],
        Duration::from_secs(60),
    )
}

/// Where the screenshots are kept (a CI artifact): `target/view-artifacts/`.
fn artifacts() -> PathBuf {
    let target = bin("gcs")
        .parent()
        .and_then(Path::parent)
        .expect("target dir")
        .join("view-artifacts");
    std::fs::create_dir_all(&target).unwrap();
    target
}

fn screenshot(browser: &Path, dir: &Path, url: &str, name: &str) {
    let path = artifacts().join(name);
    let _ = std::fs::remove_file(&path);
    browse(
        browser,
        dir,
        url,
        &[
            &format!("--screenshot={}", path.display()),
            "--window-size=1400,1000",
        ],
        Duration::from_secs(60),
    );
    let len = std::fs::metadata(&path).map_or(0, |m| m.len());
    assert!(len > 10_000, "{} is {len} bytes", path.display());
}

/// The `data-*` attributes of the first tag in `dom` that starts with `open`.
fn attrs(tag: &str) -> std::collections::BTreeMap<String, String> {
    let mut out = std::collections::BTreeMap::new();
    let mut rest = tag;
    while let Some(i) = rest.find(" data-") {
        rest = &rest[i + 6..];
        let Some(eq) = rest.find("=\"") else { break };
        let key = rest[..eq].to_string();
        let after = &rest[eq + 2..];
        let end = after.find('"').unwrap_or(after.len());
        out.insert(key, after[..end].to_string());
        rest = &after[end..];
    }
    out
}

fn tags<'a>(dom: &'a str, open: &str) -> Vec<&'a str> {
    let mut v = Vec::new();
    let mut rest = dom;
    while let Some(i) = rest.find(open) {
        let end = rest[i..].find('>').map_or(rest.len(), |e| i + e);
        v.push(&rest[i..end]);
        rest = &rest[end..];
    }
    v
}

/// The vehicle rows of the page: the attributes of each `<tr class="veh">`.
fn rows(dom: &str) -> Vec<std::collections::BTreeMap<String, String>> {
    tags(dom, "<tr class=\"veh")
        .into_iter()
        .map(attrs)
        .collect()
}

fn summary_attrs(dom: &str) -> std::collections::BTreeMap<String, String> {
    attrs(
        tags(dom, "<span id=\"summary\"")
            .first()
            .unwrap_or_else(|| panic!("no summary in the page: {dom}")),
    )
}

fn num(m: &std::collections::BTreeMap<String, String>, key: &str) -> f64 {
    m.get(key)
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no number {key} in {m:?}"))
}

/// The two followers' formation rms pooled: the rows after the leader's.
fn pooled_followers_rms(rows: &[std::collections::BTreeMap<String, String>]) -> f64 {
    (rows[1..]
        .iter()
        .map(|r| num(r, "formation-rms").powi(2))
        .sum::<f64>()
        / 2.0)
        .sqrt()
}

fn within_10_percent(what: &str, page: f64, station: f64) {
    assert!(
        (page - station).abs() <= 0.1 * station.abs().max(1e-6),
        "{what}: the page shows {page}, the ground station {station}"
    );
}

/// Every vehicle of the paper scenario is a row: sysids 1-3, leader first.
fn assert_paper_vehicles(rows: &[std::collections::BTreeMap<String, String>], sysids: bool) {
    let roles: Vec<&str> = rows
        .iter()
        .map(|r| {
            r.get("role")
                .map(String::as_str)
                .unwrap_or_else(|| panic!("a row without its role: {rows:?}"))
        })
        .collect();
    assert_eq!(roles, ["leader", "follower1", "follower2"], "{rows:?}");
    if sysids {
        let ids: Vec<&str> = rows.iter().map(|r| r["sysid"].as_str()).collect();
        assert_eq!(ids, ["1", "2", "3"], "{rows:?}");
    }
}

/// The pooled RMS of the followers' formation errors over `from <= t <= until` of a CSV, and
/// each follower's.
fn csv_rms(csv: &[(f64, Vec<f64>)], from: f64, until: f64) -> (f64, Vec<f64>) {
    let picked: Vec<&Vec<f64>> = csv
        .iter()
        .filter(|(t, _)| *t >= from && *t <= until + 1e-9)
        .map(|(_, e)| e)
        .collect();
    let n = picked.first().map_or(0, |e| e.len());
    let per: Vec<f64> = (0..n)
        .map(|i| (picked.iter().map(|e| e[i] * e[i]).sum::<f64>() / picked.len() as f64).sqrt())
        .collect();
    let pooled = (per.iter().map(|r| r * r).sum::<f64>() / n as f64).sqrt();
    (pooled, per)
}

/// The tests of this file run one at a time: each runs a real-time fleet or a browser, and
/// two at once on a small machine would measure each other.
fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

fn gcs_up_with_view(dir: &Path, duration: f64) -> (Proc, String, PathBuf) {
    let config = paper_with_duration(dir, duration);
    let out = dir.join("out");
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["up", "--quiet", "--json", "--http", "127.0.0.1:0", "--out"])
        .arg(&out)
        .arg(&config);
    let log = dir.join("gcs.log");
    let p = Proc::spawn("gcs up", cmd, &log);
    let line = wait_for_line_in_file(&log, "VIEW", Duration::from_secs(60));
    let url = field(&line, "url");
    assert!(url.starts_with("http://127.0.0.1:"), "{url}");
    (p, url, out)
}

fn serve_replay(dir: &Path, out: &Path, name: &str, config: Option<&Path>) -> (Proc, String) {
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["view", "--http", "127.0.0.1:0"]).arg(out);
    if let Some(c) = config {
        cmd.arg("--config").arg(c);
    }
    let log = dir.join(format!("{name}.log"));
    let p = Proc::spawn(name, cmd, &log);
    let line = wait_for_line_in_file(&log, "VIEW", Duration::from_secs(30));
    (p, field(&line, "url"))
}

fn summary_rms(out: &Path, predictor: &str) -> f64 {
    read_json(&out.join("summary.json"))["predictors"][predictor]["formation_rms"]
        .as_f64()
        .expect("formation_rms")
}

#[test]
fn live_page_shows_every_vehicle_with_the_stations_formation_error() {
    let _one = one_at_a_time();
    let Some(browser) = chromium() else { return };
    let dir = scratch("view-live");
    // Long enough that the last page opens well before the end, even on a loaded machine.
    let (mut gcs, url, out) = gcs_up_with_view(&dir, 16.0);
    let csv_path = out.join("formation.csv");
    wait_for_scenario_time(&csv_path, 3.0, Duration::from_secs(60));

    // During the run: ten updates, then the page stops its stream and is read.
    let dom = dump_dom(&browser, &dir, &format!("{url}?frames=10"));
    let live_rows = rows(&dom);
    assert_paper_vehicles(&live_rows, true);
    for r in &live_rows {
        assert_eq!(r["link"], "up", "{r:?}");
    }
    let live_summary = summary_attrs(&dom);
    assert_eq!(live_summary["finished"], "false", "{live_summary:?}");
    screenshot(&browser, &dir, &format!("{url}?frames=10"), "live.png");

    // A page that stays open to the end shows the run's last numbers.
    let final_dom = browse(
        &browser,
        &dir,
        &url,
        &["--dump-dom"],
        Duration::from_secs(90),
    );
    gcs.wait_ok(Duration::from_secs(60), &dir.join("gcs.log"));

    // The page during the run against the CSV the ground station wrote: the same sample.
    let csv = formation_rows(&csv_path);
    let t = num(&live_rows[1], "t");
    let (_, errs) = csv
        .iter()
        .find(|(row_t, _)| (row_t - t).abs() < 1e-9)
        .unwrap_or_else(|| panic!("no CSV row at t = {t}"));
    let (pooled, per) = csv_rms(&csv, 2.0, t);
    for (i, r) in live_rows[1..].iter().enumerate() {
        within_10_percent(
            &format!("follower {} formation error at t = {t}", i + 1),
            num(r, "formation-error"),
            errs[i],
        );
        within_10_percent(
            &format!("follower {} formation rms up to t = {t}", i + 1),
            num(r, "formation-rms"),
            per[i],
        );
    }
    within_10_percent(
        "pooled formation rms during the run",
        num(&live_summary, "formation-rms"),
        pooled,
    );

    // The page at the end against summary.json.
    let fin = summary_attrs(&final_dom);
    assert_eq!(fin["finished"], "true", "{fin:?}");
    let station = summary_rms(&out, "robust");
    within_10_percent(
        "formation rms at the end",
        num(&fin, "formation-rms"),
        station,
    );
    let final_rows = rows(&final_dom);
    assert_paper_vehicles(&final_rows, true);
    let pooled_rows = pooled_followers_rms(&final_rows);
    within_10_percent("the rows' formation rms at the end", pooled_rows, station);

    // And the finished run's folder, replayed.
    let (_viewer, replay_url) = serve_replay(&dir, &out, "gcs view up", None);
    let dom = dump_dom(&browser, &dir, &replay_url);
    check_replay(&dom, &out, "robust", true);
    screenshot(&browser, &dir, &replay_url, "replay-up.png");
}

/// The replay page's DOM against the run's own `summary.json`.
fn check_replay(dom: &str, out: &Path, predictor: &str, sysids: bool) {
    let r = rows(dom);
    assert_paper_vehicles(&r, sysids);
    let s = summary_attrs(dom);
    assert_eq!(s["predictor"], predictor, "{s:?}");
    let station = summary_rms(out, predictor);
    within_10_percent("replayed formation rms", num(&s, "formation-rms"), station);
    let pooled_rows = pooled_followers_rms(&r);
    within_10_percent("the replayed rows' formation rms", pooled_rows, station);
    for f in &r[1..] {
        assert!(num(f, "formation-error").is_finite(), "{f:?}");
    }
}

#[test]
fn replay_page_of_simulate_and_simulate_network_runs() {
    let _one = one_at_a_time();
    let Some(browser) = chromium() else { return };
    let dir = scratch("view-replay");
    let config = paper_with_duration(&dir, 8.0);
    for (name, network) in [("simulate", false), ("simulate-network", true)] {
        let out = dir.join(name);
        let mut cmd = Command::new(bin("gcs"));
        cmd.arg("simulate").arg(&config).arg("--out").arg(&out);
        if network {
            cmd.arg("--network");
        }
        let o = run_with_timeout(cmd, Duration::from_secs(120));
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let (_viewer, url) = serve_replay(&dir, &out, &format!("gcs view {name}"), None);
        let dom = dump_dom(&browser, &dir, &url);
        // Plain simulate has no vehicles.json, so no system ids of its own; every predictor
        // is a run.
        check_replay(&dom, &out, "robust", network);
        if !network {
            // With its scenario, the ids are the scenario's.
            let (_with, url) = serve_replay(&dir, &out, "gcs view --config", Some(&config));
            let dom = dump_dom(&browser, &dir, &url);
            check_replay(&dom, &out, "robust", true);
            // Five runs: the legend of their colours stands clear of the chart's title, in a
            // narrow window and in wide ones.
            for width in [700, 1000, 1600] {
                let size = format!("--window-size={width},1000");
                let args = ["--dump-dom", size.as_str()];
                let dom = browse(&browser, &dir, &url, &args, Duration::from_secs(60));
                let canvas = tags(&dom, "<canvas id=\"series\"");
                let layout = attrs(canvas.first().expect("the errors chart"))["layout"]
                    .replace("&quot;", "\"");
                let layout: serde_json::Value = serde_json::from_str(&layout).unwrap();
                let bx = |k: &str| -> Vec<f64> {
                    let b = layout[k]
                        .as_array()
                        .unwrap_or_else(|| panic!("{k}: {layout}"));
                    b.iter().map(|v| v.as_f64().unwrap()).collect()
                };
                let (title, legend) = (bx("title"), bx("legend"));
                let apart = title[2] <= legend[0]
                    || legend[2] <= title[0]
                    || title[3] <= legend[1]
                    || legend[3] <= title[1];
                assert!(
                    apart,
                    "{width} px: the legend {legend:?} overlaps the title {title:?}"
                );
            }
            let dom = dump_dom(&browser, &dir, &format!("{url}?predictor=standard&t=5"));
            check_replay(&dom, &out, "standard", true);
            let t = num(&rows(&dom)[1], "t");
            assert!((t - 5.0).abs() < 0.11, "the slider is at {t}");
        }
        screenshot(&browser, &dir, &url, &format!("replay-{name}.png"));
    }
    // A folder without a run is refused with a clear message.
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["view", "--http", "127.0.0.1:0"]).arg(&dir);
    let o = run_with_timeout(cmd, Duration::from_secs(30));
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("holds no run"), "{err}");
}

fn rss_kib(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

fn answer(addr: &str, request: &[u8]) -> String {
    let mut s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let _ = s.write_all(request);
    let mut buf = vec![0u8; 1024];
    let n = s.read(&mut buf).unwrap_or(0);
    String::from_utf8_lossy(&buf[..n]).into_owned()
}

#[test]
fn bad_clients_during_a_run_leave_its_loop_on_time() {
    let _one = one_at_a_time();
    let dir = scratch("view-flood");
    let (mut gcs, url, out) = gcs_up_with_view(&dir, 8.0);
    let addr = url
        .trim_start_matches("http://")
        .trim_end_matches('/')
        .to_string();
    wait_for_scenario_time(&out.join("formation.csv"), 1.0, Duration::from_secs(60));
    let rss_before = rss_kib(gcs.child.id());
    let start = Instant::now();
    // 100 clients ask for the stream and never read a byte.
    let stalled: Vec<TcpStream> = (0..100)
        .map(|_| {
            let mut s = TcpStream::connect(&addr).expect("connect");
            s.write_all(b"GET /api/stream HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
                .unwrap();
            s
        })
        .collect();
    // Garbage, a huge head, a write attempt: each gets its answer.
    let garbage = answer(&addr, b"\x00\x01\x02\xffnot http at all\r\n\r\n");
    assert!(garbage.starts_with("HTTP/1.1 400"), "{garbage:?}");
    let mut huge = b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nCookie: ".to_vec();
    huge.extend(std::iter::repeat_n(b'x', 64 * 1024));
    huge.extend_from_slice(b"\r\n\r\n");
    let big = answer(&addr, &huge);
    assert!(big.starts_with("HTTP/1.1 431"), "{big:?}");
    let post = answer(
        &addr,
        b"POST /api/stream HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 3\r\n\r\narm",
    );
    assert!(post.starts_with("HTTP/1.1 405"), "{post:?}");
    // The stream slots are all taken by the stalled clients: a new one is told so...
    let busy = answer(
        &addr,
        b"GET /api/stream HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n",
    );
    assert!(busy.starts_with("HTTP/1.1 503"), "{busy:?}");
    // ...and everything else still answers, at once.
    for _ in 0..20 {
        let t = Instant::now();
        let ok = answer(
            &addr,
            b"GET /api/snapshot HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n",
        );
        assert!(ok.starts_with("HTTP/1.1 200"), "{ok:?}");
        assert!(t.elapsed() < Duration::from_secs(1), "{:?}", t.elapsed());
        std::thread::sleep(Duration::from_millis(100));
    }
    // Two waves of 150 clients that ask for the whole history and read none of it.
    for _ in 0..2 {
        let wave: Vec<TcpStream> = (0..150)
            .filter_map(|_| {
                let mut s = TcpStream::connect(&addr).ok()?;
                s.write_all(b"GET /api/history HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
                    .ok()?;
                Some(s)
            })
            .collect();
        std::thread::sleep(Duration::from_millis(700));
        drop(wave);
    }
    // A page from elsewhere whose name was rebound to 127.0.0.1 is refused.
    let rebound = answer(
        &addr,
        b"GET /api/snapshot HTTP/1.1\r\nHost: evil.example\r\nConnection: close\r\n\r\n",
    );
    assert!(rebound.starts_with("HTTP/1.1 403"), "{rebound:?}");
    let rss_after = rss_kib(gcs.child.id());
    assert!(
        rss_after < rss_before + 64 * 1024,
        "memory grew from {rss_before} KiB to {rss_after} KiB in {:?}",
        start.elapsed()
    );
    drop(stalled);
    gcs.wait_ok(Duration::from_secs(60), &dir.join("gcs.log"));
    let v = read_json(&out.join("vehicles.json"));
    let (late, ticks) = (
        v["loop"]["late_ticks"].as_u64().unwrap(),
        v["loop"]["ticks"].as_u64().unwrap(),
    );
    assert!(ticks > 300, "{v}");
    println!(
        "loaded view: {late} of {ticks} ticks late, largest lateness {} s",
        v["loop"]["max_lateness"]
    );
    assert!(
        late * 100 <= ticks,
        "{late} of {ticks} ticks late: {}",
        v["loop"]
    );
    assert_eq!(v["degraded"], false);
}

#[test]
fn http_refuses_a_public_address_unless_asked() {
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["up", "--http", "0.0.0.0:0", "--out"])
        .arg(scratch("view-public").join("out"));
    let o = run_with_timeout(cmd, Duration::from_secs(30));
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("not a loopback address") && err.contains("--http-public"),
        "{err}"
    );
}

/// The paper scenario with 100 followers on a ring (ids 2-101), `duration` seconds long.
fn hundred_followers(dir: &Path, duration: f64) -> PathBuf {
    let text = std::fs::read_to_string(root().join("configs/paper.toml")).expect("paper.toml");
    let head = &text[..text.find("[[followers]]").expect("followers")];
    let mut s = head.replacen("duration = 30.0", &format!("duration = {duration:.1}"), 1);
    for i in 0..100 {
        let a = std::f64::consts::TAU * i as f64 / 100.0;
        let r = 1.0 + 0.5 * (i % 5) as f64;
        s += &format!(
            "[[followers]]\nsystem_id = {}\ninitial = [{:.3}, {:.3}, 0.0, 0.0, 0.0]\n\
             disturbance = {{ kind = \"paper\", index = {} }}\nformation = [\n  \
             {{ at = 0.0, offset = [{:.3}, {:.3}] }},\n  {{ at = 2.5, offset = [{:.3}, {:.3}] }},\n]\n\n",
            i + 2,
            -1.0 + 1.5 * a.cos(),
            1.5 * a.sin(),
            1 + i % 2,
            r * a.cos(),
            r * a.sin(),
            (r + 0.5) * (a + 0.3).cos(),
            (r + 0.5) * (a + 0.3).sin(),
        );
    }
    let path = dir.join("hundred.toml");
    std::fs::write(&path, s).unwrap();
    path
}

#[test]
fn replay_page_of_a_hundred_followers() {
    let _one = one_at_a_time();
    let Some(browser) = chromium() else { return };
    let dir = scratch("view-hundred");
    let config = hundred_followers(&dir, 4.0);
    let out = dir.join("out");
    let mut cmd = Command::new(bin("gcs"));
    // Quiet logs: a hundred vehicles' events would fill the pipe that is read only at the end.
    cmd.args(["simulate", "--network", "--out"])
        .arg(&out)
        .arg(&config)
        .env("RUST_LOG", "warn");
    let o = run_with_timeout(cmd, Duration::from_secs(120));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["view", "--http", "127.0.0.1:0", "--config"])
        .arg(&config)
        .arg(&out);
    let log = dir.join("gcs-view.log");
    let _viewer = Proc::spawn("gcs view", cmd, &log);
    let url = field(
        &wait_for_line_in_file(&log, "VIEW", Duration::from_secs(30)),
        "url",
    );
    let dom = dump_dom(&browser, &dir, &format!("{url}?t=3"));
    let r = rows(&dom);
    assert_eq!(r.len(), 101, "every vehicle is a row");
    for (k, row) in r.iter().enumerate() {
        assert_eq!(row["sysid"], (k + 1).to_string(), "{row:?}");
    }
    let s = summary_attrs(&dom);
    within_10_percent(
        "formation rms of 100 followers",
        num(&s, "formation-rms"),
        summary_rms(&out, "robust"),
    );
    screenshot(&browser, &dir, &format!("{url}?t=3"), "replay-100.png");
}

/// The whole answer to GET `path` (the server closes after it).
fn fetch(addr: &str, path: &str) -> String {
    let mut s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).expect("the whole answer");
    text
}

#[test]
fn gcs_run_serves_the_view_of_vehicles_it_waits_for() {
    let _one = one_at_a_time();
    let dir = scratch("view-run");
    let config = paper_with_duration(&dir, 3.0);
    // No vehicle runs: the ground station waits, then goes on without them; the page shows
    // every vehicle of the scenario as it stands.
    let (mut gcs, _port) = gcs_run(&dir, &config, 5.0, &["--http", "127.0.0.1:0"]);
    let line = wait_for_line_in_file(&dir.join("gcs.log"), "VIEW", Duration::from_secs(30));
    let addr = field(&line, "url")
        .trim_start_matches("http://")
        .trim_end_matches('/')
        .to_string();
    let reply = fetch(&addr, "/api/snapshot");
    let body = &reply[reply.find("\r\n\r\n").expect("a body") + 4..];
    let snap: serde_json::Value = serde_json::from_str(body).expect("JSON snapshot");
    let v = snap["vehicles"].as_array().expect("vehicles");
    let ids: Vec<u64> = v.iter().map(|v| v["sysid"].as_u64().unwrap()).collect();
    assert_eq!(ids, [1, 2, 3], "{snap}");
    assert!(v.iter().all(|v| v["link"] == "waiting"), "{snap}");
    let info = answer(
        &addr,
        b"GET /api/info HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n",
    );
    assert!(info.contains("\"mode\":\"live\""), "{info}");
    gcs.signal(libc::SIGTERM);
    assert!(
        gcs.wait(Duration::from_secs(30)).is_some(),
        "gcs run did not stop"
    );
}

// ---------- telemetry logs of other tools, and the map ----------

/// The JSON document at `path` of the view at `url`.
fn get_json(url: &str, path: &str) -> serde_json::Value {
    let addr = url.trim_start_matches("http://").trim_end_matches('/');
    let reply = fetch(addr, path);
    let body = &reply[reply.find("\r\n\r\n").expect("a body") + 4..];
    serde_json::from_str(body).unwrap_or_else(|e| panic!("{path}: {e}: {body:.200}"))
}

/// The `data-*` attributes of the first `<canvas id="NAME"`.
fn canvas_attrs(dom: &str, id: &str) -> std::collections::BTreeMap<String, String> {
    let open = format!("<canvas id=\"{id}\"");
    attrs(
        tags(dom, &open)
            .first()
            .unwrap_or_else(|| panic!("no canvas {id}")),
    )
}

/// Per vehicle, how many points of its track the field drew (`data-tracks`: "sysid:points").
fn tracks_drawn(dom: &str) -> std::collections::BTreeMap<String, usize> {
    canvas_attrs(dom, "field")
        .get("tracks")
        .map(String::as_str)
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|t| {
            let (id, n) = t.split_once(':')?;
            Some((id.to_string(), n.parse().ok()?))
        })
        .collect()
}

/// The page of `url` once drawn (a window size, so that its canvases are laid out and drawn).
fn drawn_dom(browser: &Path, dir: &Path, url: &str) -> String {
    let args = ["--dump-dom", "--window-size=1400,1000"];
    browse(browser, dir, url, &args, Duration::from_secs(60))
}

/// `gcs view PATH` with `extra` arguments: the server and its URL, and its stderr.
fn serve_view(dir: &Path, path: &Path, name: &str, extra: &[&str]) -> (Proc, String, String) {
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["view", "--http", "127.0.0.1:0"])
        .arg(path)
        .args(extra);
    let log = dir.join(format!("{name}.log"));
    let p = Proc::spawn(name, cmd, &log);
    let line = wait_for_line_in_file(&log, "VIEW", Duration::from_secs(30));
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    (p, field(&line, "url"), text)
}

#[test]
fn a_tlog_written_by_mavproxy_shows_every_vehicle_its_track_modes_and_formation_error() {
    let _one = one_at_a_time();
    let Some(browser) = chromium() else { return };
    let dir = scratch("view-mavproxy-tlog");
    let config = paper_with_duration(&dir, 8.0);
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    // MAVProxy listens for the ground station's --forward and logs what it sees (and its own
    // heartbeats, a ground station's) to a tlog of its own.
    let tlog = dir.join("mavproxy.tlog");
    let mut cmd = Command::new(python_with_peers());
    cmd.args(["-m", "MAVProxy.mavproxy", "--daemon", "--master"])
        .arg(format!("udpin:127.0.0.1:{port}"))
        .args(["--default-modules", "link", "--logfile"])
        .arg(&tlog)
        .env("PYTHONUNBUFFERED", "1")
        .current_dir(&dir);
    let mut mavproxy = Proc::spawn("MAVProxy", cmd, &dir.join("mavproxy.log"));
    // MAVProxy has opened its log when it says so: the fleet starts after.
    mavproxy.line_with("Telemetry log", Duration::from_secs(60));
    let out = dir.join("out");
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["up", "--quiet", "--forward"])
        .arg(format!("udpout:127.0.0.1:{port}"))
        .arg(&config)
        .arg("--out")
        .arg(&out);
    let mut gcs = Proc::spawn("gcs up", cmd, &dir.join("gcs.log"));
    gcs.wait_ok(Duration::from_secs(90), &dir.join("gcs.log"));
    mavproxy.signal(libc::SIGINT);
    let _ = mavproxy.wait(Duration::from_secs(10));
    drop(mavproxy);
    assert!(tlog.is_file(), "MAVProxy wrote no {}", tlog.display());

    let (_viewer, url, log) = serve_view(
        &dir,
        &tlog,
        "gcs view tlog",
        &["--config", config.to_str().unwrap()],
    );
    let tl = log
        .lines()
        .find(|l| l.starts_with("TLOG"))
        .expect("a TLOG line");
    println!("{tl}");
    let dom = drawn_dom(&browser, &dir, &url);
    // The three vehicles, the leader first; MAVProxy's own heartbeats and the ground station's
    // are no vehicle's.
    let r = rows(&dom);
    assert_paper_vehicles(&r, true);
    for row in &r {
        let modes = &row["modes"];
        assert!(modes.contains("FORMATION armed"), "{row:?}");
        assert!(modes.starts_with("HOLD disarmed"), "{row:?}");
    }
    let tracks = tracks_drawn(&dom);
    for id in ["1", "2", "3"] {
        // The log runs about 8 s at 10 samples a second.
        assert!(tracks.get(id).copied().unwrap_or(0) >= 50, "{tracks:?}");
    }
    // The map is on (a tlog, and the scenario's home): a grid in degrees about the home.
    let f = canvas_attrs(&dom, "field");
    assert_eq!(f["map"], "true", "{f:?}");
    let lat: Vec<f64> = f["grid-lat"]
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    assert!(
        lat.len() >= 2 && lat.iter().all(|l| (l + 35.363261).abs() < 0.01),
        "{f:?}"
    );
    assert!(
        num(&f, "scale-m") > 0.0 && num(&f, "scale-px") > 20.0,
        "{f:?}"
    );
    // The modes over time drawn: a lane per vehicle.
    let drawn: serde_json::Value =
        serde_json::from_str(&canvas_attrs(&dom, "modes")["drawn"].replace("&quot;", "\""))
            .unwrap();
    assert_eq!(drawn.as_array().map(Vec::len), Some(3), "{drawn}");
    // The followers' formation error from the log's positions against the station's own:
    // the same order (a wrong slot or leader would be metres off, not hundredths); they
    // differ by sampling (the log's positions as MAVProxy received them, sampled at 10 Hz,
    // against the station's at 50 Hz).
    let s = summary_attrs(&dom);
    let page = num(&s, "formation-rms");
    let station = summary_rms(&out, "robust");
    println!("formation rms: from MAVProxy's tlog {page:.5} m, the station's {station:.5} m");
    assert!(
        page < 2.0 * station && page > 0.5 * station,
        "{page} against {station}"
    );
    screenshot(&browser, &dir, &url, "replay-mavproxy-tlog.png");
}

#[test]
fn a_tlog_of_the_real_ardurover_firmware_driven_in_guided_shows_its_track_and_modes() {
    let Some(firmware) = common::sitl::ardurover_or_skip("the ArduPilot Rover tlog view") else {
        return;
    };
    let _one = one_at_a_time();
    let Some(browser) = chromium() else { return };
    let dir = scratch("view-ardurover-tlog");
    let port = common::sitl::free_udp_port();
    let tlog = dir.join("rover.tlog");
    // A pymavlink script (a user's own ground control) logs what the firmware sends, arms it
    // in GUIDED as soon as it may and drives it north at 1 m/s for 8 s.
    let mut cmd = Command::new(python_with_peers());
    cmd.arg(root().join("tests/tools/drive_rover.py"))
        .arg(port.to_string())
        .arg(&tlog)
        .args(["100", "8"])
        .env("PYTHONUNBUFFERED", "1");
    let mut script = Proc::spawn("drive_rover.py", cmd, &dir.join("drive.log"));
    let home = [-35.363261, 149.165230, 584.0, 0.0];
    let spec = common::sitl::RoverSpec {
        sysid: 7,
        home,
        serial0_port: port,
        serial1_port: None,
        params: Vec::new(),
    };
    let _rover = common::sitl::Ardurover::start(&firmware, &dir, &spec);
    script.line_with("ARMED", Duration::from_secs(100));
    script.line_with("DRIVEN", Duration::from_secs(20));
    script.wait_ok(Duration::from_secs(10), &dir.join("drive.log"));
    drop(_rover);

    let (_viewer, url, log) = serve_view(&dir, &tlog, "gcs view rover tlog", &[]);
    let tl = log
        .lines()
        .find(|l| l.starts_with("TLOG"))
        .expect("a TLOG line");
    println!("{tl}");
    let dom = drawn_dom(&browser, &dir, &url);
    let r = rows(&dom);
    assert_eq!(r.len(), 1, "one vehicle: {r:?}");
    assert_eq!(r[0]["sysid"], "7", "{r:?}");
    assert_eq!(r[0]["role"], "ardupilot-rover", "{r:?}");
    // Its modes over time: booted disarmed, armed in GUIDED, then HOLD.
    let modes: Vec<&str> = r[0]["modes"].split(',').collect();
    let at = |m: &str| modes.iter().position(|x| *x == m);
    let guided = at("GUIDED armed").unwrap_or_else(|| panic!("{modes:?}"));
    assert!(
        modes[..guided].iter().all(|m| m.ends_with("disarmed")),
        "{modes:?}"
    );
    assert!(
        modes[guided..].iter().any(|m| m.starts_with("HOLD")),
        "{modes:?}"
    );
    let tracks = tracks_drawn(&dom);
    assert!(tracks.get("7").copied().unwrap_or(0) >= 20, "{tracks:?}");
    // About its own home, which it reported (HOME_POSITION) where it was started.
    let info = get_json(&url, "/api/info");
    let h = info["home"].as_array().expect("a home");
    assert!((h[0].as_f64().unwrap() - home[0]).abs() < 1e-5, "{info}");
    assert!((h[1].as_f64().unwrap() - home[1]).abs() < 1e-5, "{info}");
    // It moved north by more than half the 8 m it was sent, and little east.
    let replay = get_json(&url, "/api/replay");
    let track: Vec<[f64; 2]> = replay["runs"][0]["leader"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|p| Some([p[0].as_f64()?, p[1].as_f64()?]))
        .collect();
    let north = track.iter().map(|p| p[0]).fold(f64::NEG_INFINITY, f64::max)
        - track.first().map_or(0.0, |p| p[0]);
    let east = track.iter().map(|p| p[1].abs()).fold(0.0, f64::max);
    println!(
        "the rover's track: {} samples, {north:.2} m north, at most {east:.2} m east",
        track.len()
    );
    assert!(
        north > 4.0 && east < north / 2.0,
        "{north} m north, {east} m east"
    );
    screenshot(&browser, &dir, &url, "replay-ardurover-tlog.png");
}

/// A PNG of one pixel of colour `rgb`: signature, IHDR, IDAT (a stored deflate block) and IEND,
/// each with its CRC.
fn png(rgb: [u8; 3]) -> Vec<u8> {
    fn crc32(bytes: &[u8]) -> u32 {
        let mut c = 0xFFFF_FFFFu32;
        for &b in bytes {
            c ^= u32::from(b);
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
        }
        !c
    }
    fn chunk(out: &mut Vec<u8>, kind: &[u8], data: &[u8]) {
        out.extend((data.len() as u32).to_be_bytes());
        let body: Vec<u8> = kind.iter().chain(data).copied().collect();
        out.extend(&body);
        out.extend(crc32(&body).to_be_bytes());
    }
    let raw = [0, rgb[0], rgb[1], rgb[2]]; // filter byte 0, then the pixel
    let (mut a, mut b) = (1u32, 0u32);
    for &x in &raw {
        a = (a + u32::from(x)) % 65521;
        b = (b + a) % 65521;
    }
    let mut zlib = vec![0x78, 0x01, 0x01, 4, 0, !4u8, 0xFF];
    zlib.extend(raw);
    zlib.extend(((b << 16) | a).to_be_bytes());
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend(1u32.to_be_bytes());
    ihdr.extend(1u32.to_be_bytes());
    ihdr.extend([8, 2, 0, 0, 0]); // 8 bits, RGB
    chunk(&mut out, b"IHDR", &ihdr);
    chunk(&mut out, b"IDAT", &zlib);
    chunk(&mut out, b"IEND", &[]);
    out
}

/// A tile server of the test's own on 127.0.0.1: a PNG for every GET, the paths it was asked
/// for recorded. Its template, and the paths.
fn tile_server() -> (String, std::sync::Arc<std::sync::Mutex<Vec<String>>>) {
    use std::io::BufRead;
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let asked = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let seen = asked.clone();
    std::thread::spawn(move || {
        let body = png([120, 180, 120]);
        for conn in listener.incoming() {
            let Ok(mut conn) = conn else { continue };
            let _ = conn.set_read_timeout(Some(Duration::from_secs(5)));
            let mut reader = std::io::BufReader::new(conn.try_clone().unwrap());
            let mut line = String::new();
            if reader.read_line(&mut line).is_err() {
                continue;
            }
            // The rest of the head.
            loop {
                let mut h = String::new();
                if reader.read_line(&mut h).map_or(true, |n| n == 0) || h == "\r\n" {
                    break;
                }
            }
            if let Some(path) = line.split_whitespace().nth(1) {
                seen.lock().unwrap().push(path.to_string());
            }
            let head = format!(
                "HTTP/1.1 200 OK\r\nContent-Type: image/png\r\nContent-Length: {}\r\n\
                 Connection: close\r\n\r\n",
                body.len()
            );
            let _ = conn.write_all(head.as_bytes());
            let _ = conn.write_all(&body);
        }
    });
    (
        format!("http://127.0.0.1:{port}/{{z}}/{{x}}/{{y}}.png"),
        asked,
    )
}

/// The XYZ tile of `lat`, `lon` at zoom `z` (Web Mercator, as OpenStreetMap numbers them).
fn tile_of(lat: f64, lon: f64, z: u32) -> (u32, u32) {
    let n = f64::from(1u32 << z);
    let r = lat.to_radians();
    let x = ((lon + 180.0) / 360.0 * n).floor() as u32;
    let y =
        ((1.0 - (r.tan() + 1.0 / r.cos()).ln() / std::f64::consts::PI) / 2.0 * n).floor() as u32;
    (x, y)
}

/// The page's tiles: the zoom, the keys requested and drawn.
fn page_tiles(dom: &str) -> (u32, Vec<String>, Vec<String>) {
    let f = canvas_attrs(dom, "field");
    let z = f
        .get("tile-zoom")
        .and_then(|z| z.parse().ok())
        .unwrap_or_else(|| panic!("no tiles drawn: {f:?}"));
    let list = |k: &str| f[k].split_whitespace().map(str::to_string).collect();
    (z, list("tiles-requested"), list("tiles-drawn"))
}

/// The `Content-Security-Policy` header of the page at `url`.
fn csp_of(url: &str) -> String {
    let reply = fetch(url.trim_start_matches("http://").trim_end_matches('/'), "/");
    reply
        .lines()
        .find_map(|l| {
            l.to_ascii_lowercase()
                .starts_with("content-security-policy:")
                .then(|| l.to_string())
        })
        .unwrap_or_else(|| panic!("no CSP: {reply:.300}"))
}

#[test]
fn map_tiles_come_from_the_template_for_the_home_and_only_with_tiles() {
    let _one = one_at_a_time();
    let Some(browser) = chromium() else { return };
    let dir = scratch("view-tiles");
    let config = paper_with_duration(&dir, 4.0);
    let out = dir.join("out");
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["up", "--quiet", "--out"]).arg(&out).arg(&config);
    let o = run_with_timeout(cmd, Duration::from_secs(60));
    // Only its tlog is used here: a run a loaded machine degraded (exit 3) wrote one too.
    assert!(
        o.status.success() || o.status.code() == Some(DEGRADED),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let tlog = out.join("telemetry.tlog");
    let (template, asked) = tile_server();
    let port = template
        .split(':')
        .nth(2)
        .unwrap()
        .split('/')
        .next()
        .unwrap()
        .to_string();

    // Our own tlog, with tiles: its home is its first fix, the leader's start at the scenario's
    // home.
    let (viewer, url, _) = serve_view(&dir, &tlog, "gcs view tiles", &["--tiles", &template]);
    let csp = csp_of(&url);
    assert!(
        csp.contains(&format!("img-src 'self' http://127.0.0.1:{port};")),
        "{csp}"
    );
    let info = get_json(&url, "/api/info");
    assert_eq!(info["tiles"], template.as_str(), "{info}");
    let home = [
        info["home"][0].as_f64().unwrap(),
        info["home"][1].as_f64().unwrap(),
    ];
    assert!(
        (home[0] + 35.363261).abs() < 1e-6 && (home[1] - 149.165230).abs() < 1e-6,
        "{info}"
    );
    let dom = drawn_dom(&browser, &dir, &url);
    let (z, requested, drawn) = page_tiles(&dom);
    let (x, y) = tile_of(home[0], home[1], z);
    let key = format!("{z}/{x}/{y}");
    println!("zoom {z}: the page asked for {requested:?}, drew {drawn:?}");
    assert!(requested.contains(&key), "{key} not in {requested:?}");
    assert!(drawn.contains(&key), "{key} not drawn: {drawn:?}");
    let paths = asked.lock().unwrap().clone();
    assert!(
        paths.contains(&format!("/{key}.png")),
        "the server was asked for {paths:?}"
    );
    drop(viewer);

    // Without --tiles: no tile asked for, and no image source but the view itself.
    let before = asked.lock().unwrap().len();
    let (_plain, url, _) = serve_view(&dir, &tlog, "gcs view no tiles", &[]);
    assert!(!csp_of(&url).contains("img-src"));
    let dom = drawn_dom(&browser, &dir, &url);
    let f = canvas_attrs(&dom, "field");
    assert_eq!(f["map"], "true", "{f:?}");
    assert!(
        !f.contains_key("tile-zoom") && !f.contains_key("tiles-requested"),
        "{f:?}"
    );
    assert_eq!(
        asked.lock().unwrap().len(),
        before,
        "a tile was asked for without --tiles"
    );

    // A template that is not one is refused, saying what is expected.
    for bad in [
        "ftp://127.0.0.1/{z}/{x}/{y}.png",
        "http://127.0.0.1/{z}/{x}.png",
    ] {
        let mut cmd = Command::new(bin("gcs"));
        cmd.args(["view", "--http", "127.0.0.1:0", "--tiles", bad])
            .arg(&tlog);
        let o = run_with_timeout(cmd, Duration::from_secs(30));
        assert!(!o.status.success(), "{bad} accepted");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains("--tiles") && err.contains("{z}, {x} and {y}"),
            "{err}"
        );
    }

    // A folder alone has no home to put tiles about: refused, saying what gives one.
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["view", "--http", "127.0.0.1:0", "--tiles", &template])
        .arg(&out);
    let o = run_with_timeout(cmd, Duration::from_secs(30));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("add --config"), "{err}");

    // `gcs up` refuses it before it starts anything.
    let mut cmd = Command::new(bin("gcs"));
    cmd.args([
        "up",
        "--http",
        "127.0.0.1:0",
        "--tiles",
        "http://127.0.0.1/{z}/{x}.png",
    ])
    .arg("--out")
    .arg(dir.join("refused"));
    let o = run_with_timeout(cmd, Duration::from_secs(30));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("no {y}"), "{err}");
    assert!(
        !dir.join("refused/logs").exists(),
        "gcs up started before refusing"
    );

    // The live view of `gcs up --tiles`: the same tiles under the running fleet.
    let before = asked.lock().unwrap().len();
    let mut cmd = Command::new(bin("gcs"));
    cmd.args([
        "up",
        "--quiet",
        "--http",
        "127.0.0.1:0",
        "--tiles",
        &template,
        "--out",
    ])
    .arg(dir.join("live"))
    .arg(paper_with_duration(&dir, 10.0));
    let log = dir.join("gcs-live.log");
    let mut live = Proc::spawn("gcs up --tiles", cmd, &log);
    let url = field(
        &wait_for_line_in_file(&log, "VIEW", Duration::from_secs(60)),
        "url",
    );
    assert!(csp_of(&url).contains(&format!("img-src 'self' http://127.0.0.1:{port};")));
    wait_for_scenario_time(
        &dir.join("live/formation.csv"),
        1.0,
        Duration::from_secs(60),
    );
    let dom = drawn_dom(&browser, &dir, &format!("{url}?frames=5"));
    let (z, _, drawn) = page_tiles(&dom);
    let (x, y) = tile_of(home[0], home[1], z);
    assert!(
        drawn.contains(&format!("{z}/{x}/{y}")),
        "live: {z}/{x}/{y} not drawn: {drawn:?}"
    );
    assert!(asked.lock().unwrap().len() > before);
    let status = live
        .wait(Duration::from_secs(60))
        .expect("gcs up --tiles ends");
    assert!(
        status.success() || status.code() == Some(DEGRADED),
        "gcs up --tiles: {status}"
    );
}

/// `gcs up`'s exit status when a loaded machine degraded its run (it finished, outputs
/// written).
const DEGRADED: i32 = 3;

#[test]
fn the_live_page_shows_the_operators_hold_and_resume() {
    let _one = one_at_a_time();
    let Some(browser) = chromium() else { return };
    let dir = scratch("view-operator");
    let (mut gcs, url, out) = gcs_up_with_view(&dir, 12.0);
    wait_for_scenario_time(&out.join("formation.csv"), 2.0, Duration::from_secs(60));
    // Without a terminal, SIGUSR1 holds every vehicle (gcs/src/controls.rs).
    gcs.signal(libc::SIGUSR1);
    let held = Instant::now();
    while !std::fs::read_to_string(out.join("events.log"))
        .unwrap_or_default()
        .contains("operator hold all")
    {
        assert!(held.elapsed() < Duration::from_secs(5), "SIGUSR1 not taken");
        std::thread::sleep(Duration::from_millis(20));
    }
    let dom = dump_dom(&browser, &dir, &format!("{url}?frames=5"));
    let op = attrs(tags(&dom, "<span id=\"operator\"")[0]);
    assert_eq!(op["paused"], "true", "{op:?}");
    assert_eq!(op["events"], "1", "{op:?}");
    assert!(
        dom.contains("PAUSED by the operator") && dom.contains("hold all"),
        "page text"
    );
    // Every vehicle's mode cell says why it is held.
    let held_rows: Vec<_> = rows(&dom)
        .into_iter()
        .filter(|r| r.get("mode").is_some_and(|m| m.contains("held(operator)")))
        .collect();
    assert_eq!(held_rows.len(), 3, "{:?}", rows(&dom));
    gcs.signal(libc::SIGUSR2);
    let dom = dump_dom(&browser, &dir, &format!("{url}?frames=5"));
    let op = attrs(tags(&dom, "<span id=\"operator\"")[0]);
    assert_eq!(
        (op["paused"].as_str(), op["events"].as_str()),
        ("false", "2"),
        "{op:?}"
    );
    assert!(dom.contains("resume"), "the resume on the page");
    gcs.wait(Duration::from_secs(60))
        .expect("gcs up ends by itself");
}
