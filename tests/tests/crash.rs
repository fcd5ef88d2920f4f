//! Crashes: the ground station killed with SIGKILL loses at most about a second of log and
//! leaves a log that parses up to the cut; its children go with it; one started again in
//! its place has the vehicles back within a second. (What a leader's death
//! does to the followers is logic, tested on virtual time in gcs/tests/network_world.rs.)

mod common;

use common::*;
use proto::tlog::TlogReader;
use std::process::Command;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

fn unix_micros() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64
}

#[test]
fn sigkill_of_the_ground_station_loses_at_most_the_last_second() {
    let dir = scratch("kill9");
    let out = dir.join("out");
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["up", "--quiet", "--out"]).arg(&out);
    let mut gcs = Proc::spawn("gcs up", cmd, &dir.join("gcs.log"));
    let csv = out.join("formation.csv");
    wait_for_scenario_time(&csv, 6.0, Duration::from_secs(40));
    let killed_at = unix_micros();
    gcs.signal(libc::SIGKILL);
    gcs.wait(Duration::from_secs(5)).expect("killed gcs exits");
    // The children get SIGTERM from the kernel when their parent dies.
    let needle = out.to_str().unwrap().to_string();
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let left = processes()
            .iter()
            .filter(|p| p.cmdline.contains(&needle))
            .count();
        if left == 0 {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "{left} children outlived the killed ground station"
        );
        std::thread::sleep(Duration::from_millis(50));
    }

    // The tlog parses up to where it stops, and is at most about a second behind the kill
    // (flushed once a second; 0.5 s margin for scheduling).
    let tlog = out.join("telemetry.tlog");
    let mut last = 0;
    let mut frames = 0;
    let mut reader = TlogReader::open(&tlog).unwrap();
    for rec in reader.by_ref() {
        let rec = rec.expect("every record before the cut is whole");
        assert!(rec.unix_micros >= last, "timestamps go back");
        last = rec.unix_micros;
        frames += 1;
    }
    assert!(frames > 1000, "only {frames} frames");
    let behind = killed_at.saturating_sub(last) as f64 / 1e6;
    assert!(behind < 1.5, "the log stops {behind} s before the kill");
    let report = pymavlink_tlog(&tlog);
    assert!(
        report["messages"].as_u64().unwrap() >= frames - 1,
        "{report}"
    );
    // The CSV too: every whole row parses, and it reaches at least what was seen flushed
    // before the kill.
    let rows = formation_rows_if_any(&csv);
    assert!(
        rows.last().unwrap().0 >= 6.0,
        "CSV ends at {} s",
        rows.last().unwrap().0
    );

    // A copy cut in the middle of a frame still parses up to the cut.
    let bytes = std::fs::read(&tlog).unwrap();
    let cut = dir.join("cut.tlog");
    std::fs::write(&cut, &bytes[..bytes.len() / 2 + 7]).unwrap();
    let mut reader = TlogReader::open(&cut).unwrap();
    let whole = reader.by_ref().map_while(Result::ok).count();
    assert!(
        whole as u64 > frames / 3,
        "only {whole} records before the cut"
    );
    let report = pymavlink_tlog(&cut);
    assert!(
        report["messages"].as_u64().unwrap() as usize >= whole - 1,
        "{report}"
    );
    let _ = std::fs::remove_dir_all(dir);
}

/// `gcs run` on `config` (a 10 s wait) with vehicles 1, 2 and 3 sending to its port.
fn gcs_run_with_three_vehicles(
    dir: &std::path::Path,
    config: &std::path::Path,
) -> (Proc, u16, Vec<Proc>) {
    let (gcs, port) = gcs_run(dir, config, 10.0, &[]);
    let addr = format!("udpout:127.0.0.1:{port}");
    let vehicles = [1, 2, 3]
        .iter()
        .map(|id| vehicle(*id, &addr, dir, &[]))
        .collect();
    (gcs, port, vehicles)
}

#[test]
fn a_ground_station_that_cannot_keep_up_says_so_and_exits_3() {
    let dir = scratch("overload");
    let config = paper_with_duration(&dir, 8.0);
    let (mut gcs, _port, _vehicles) = gcs_run_with_three_vehicles(&dir, &config);
    let csv = dir.join("out/formation.csv");
    wait_for_scenario_time(&csv, 2.0, Duration::from_secs(30));
    // Stopped for 1.5 s, as an overloaded machine would starve it: some 75 ticks of about
    // 400 run late when it goes on.
    gcs.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(1500));
    gcs.signal(libc::SIGCONT);
    let status = gcs
        .wait(Duration::from_secs(60))
        .expect("gcs run did not finish");
    let log = std::fs::read_to_string(dir.join("gcs.log")).unwrap();
    assert_eq!(status.code(), Some(3), "{log}");
    assert!(log.contains("degraded by overload"), "{log}");
    let events = std::fs::read_to_string(dir.join("out/events.log")).unwrap();
    assert!(events.contains("overload: cannot keep up"), "{events}");
    let vehicles = read_json(&dir.join("out/vehicles.json"));
    assert_eq!(vehicles["degraded"], true);
    let late = vehicles["loop"]["late_ticks"].as_u64().unwrap();
    assert!(late > 40, "{}", vehicles["loop"]);
    let max = vehicles["loop"]["max_lateness"].as_f64().unwrap();
    assert!((1.2..2.5).contains(&max), "{}", vehicles["loop"]);
    let _ = std::fs::remove_dir_all(dir);
}

/// The paper scenario cut to `duration`, with no delay: the vehicles here talk to the ground
/// station directly, without a link emulator, so a horizon of 0.4 s would put every follower
/// 0.4 s ahead of its slot (about 0.08 m on the paper's circle).
fn undelayed_paper(dir: &std::path::Path, duration: f64) -> std::path::PathBuf {
    let path = paper_with_duration(dir, duration);
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("delay = 0.4"));
    std::fs::write(&path, text.replacen("delay = 0.4", "delay = 0.0", 1)).unwrap();
    path
}

#[test]
fn a_ground_station_killed_and_restarted_has_its_vehicles_back_within_a_second() {
    let dir = scratch("restart");
    let config = undelayed_paper(&dir, 30.0);
    let (mut first, port, mut vehicles) = gcs_run_with_three_vehicles(&dir, &config);
    wait_for_scenario_time(&dir.join("out/formation.csv"), 4.0, Duration::from_secs(30));
    first.signal(libc::SIGKILL);
    first
        .wait(Duration::from_secs(5))
        .expect("killed gcs exits");

    // A new ground station on the same port: its clock starts at 0, far behind the one the
    // vehicles knew, so its first setpoints all look stale to them.
    let second_dir = dir.join("second");
    std::fs::create_dir_all(&second_dir).unwrap();
    let short = undelayed_paper(&second_dir, 8.0);
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["run", "--quiet", "--json", "--wait", "10", "--config"])
        .arg(&short)
        .arg("--out")
        .arg(second_dir.join("out"));
    for id in 1..=3 {
        cmd.args(["--vehicle", &format!("{id}=udpin:127.0.0.1:{port}")]);
    }
    let log = second_dir.join("gcs.log");
    let mut second = Proc::spawn("second gcs run", cmd, &log);
    let status = second
        .wait(Duration::from_secs(60))
        .expect("the second gcs run did not finish");
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(status.success(), "{text}");

    // Each vehicle saw the clock start again once and refused only the new station's first
    // setpoints: the 25th stale one in a row makes a restart, so fewer than 50 refused (one
    // second at 50 Hz) means it tracked again within a second of them.
    for v in &mut vehicles {
        let stats = v.stop_for_stats();
        assert_eq!(stats["gcs_restarts"], 1, "{}: {stats}", v.name);
        let stale = stats["drops"]["stale"].as_u64().unwrap();
        assert!((24..50).contains(&stale), "{}: {stats}", v.name);
    }
    let events = std::fs::read_to_string(second_dir.join("out/events.log")).unwrap();
    for id in 1..=3 {
        assert!(
            events.contains(&format!("mode sysid={id} tracking")),
            "{events}"
        );
    }
    // And the formation holds under the new station once the leader is back on its circle
    // (about 0.01 m from 5 s on, measured; the bound leaves 5x).
    let end: Vec<_> = formation_rows(&second_dir.join("out/formation.csv"))
        .into_iter()
        .filter(|(t, _)| *t >= 5.0)
        .collect();
    assert!(end.len() > 100, "{} rows", end.len());
    for i in 0..2 {
        let worst = end.iter().map(|(_, e)| e[i]).fold(0.0, f64::max);
        assert!(worst < 0.05, "follower {} not back: {worst} m", i + 1);
    }
    let _ = std::fs::remove_dir_all(dir);
}
