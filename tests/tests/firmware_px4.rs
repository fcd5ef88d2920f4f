//! The ground station against PX4's own firmware: PX4's SITL with its SIH Ackermann rover
//! (airframe 10045) as the follower of `configs/px4-rover.toml`, behind a 0.4 s downlink
//! (`link-emu`), our own `vehicle-sim` as the leader, `gcs run` as the station. Without the
//! firmware ([`common::px4::px4_or_skip`]) the test says so and passes.
//!
//! Two PX4 boots (a fresh one each: after Hold, PX4's Offboard keeps the Auto mode's
//! acceptance radius and goes stop-and-go):
//! 1. **The law**: the scenario with `px4_lead = false`, the slot itself sent. The station arms
//!    it in OFFBOARD with no help (pre-stream, OFFBOARD, arm; its refusals before it is ready
//!    retried) and sets its Offboard-loss failsafe to Hold; the formation error after the
//!    switch window, the rover's braking distance, must be within 1.2 times what the network
//!    world (`gcs simulate --network`, the `px4` profile of `vehicle-sim`) gives on the same
//!    file.
//! 2. **The lead, then the failsafe**: `configs/px4-rover.toml` as it is, the position led by
//!    the braking distance: the error must be well under the first part's and within 1.2x of
//!    the profile's for one of the seeds of its heading estimate's wander (the firmware's
//!    heading estimate, which its law steers by, is 0.13 rad off its track on average and
//!    wanders by 0.15 rad, differently in every run: so does its error, 0.059-0.083 m in the
//!    runs measured; `vehicle-sim`'s `PX4_YAW_BIAS`, `PX4_YAW_WANDER`); then the station is killed
//!    (SIGKILL) and, read on the port the station used, the rover's heartbeat must show
//!    AUTO.LOITER (Hold) within COM_OF_LOSS_T, the link's delay and a bound, and it must stay
//!    armed there.

mod common;

use common::px4::{heartbeats_until, px4_or_skip, Px4, Px4Spec};
use common::sitl::{offset_geodetic, ran_in_real_time};
use common::{bin, field, link_emu, read_json, root, run_with_timeout, scratch, vehicle, Proc};
use proto::autopilot::px4 as modes;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

/// The scenario's home and the follower's initial position (x north, y east) in
/// `configs/px4-rover.toml`.
const HOME: [f64; 3] = [-35.363261, 149.165230, 584.0];
const FOLLOWER_AT: [f64; 2] = [-1.5, 1.5];
const DELAY: f64 = 0.4;
/// PX4's COM_OF_LOSS_T default [s].
const OFFBOARD_LOSS: f64 = 1.0;
/// What the Hold may take beyond COM_OF_LOSS_T and the link's delay [s]: PX4 sends its
/// heartbeat once a second, its commander reacts within a few cycles.
const HOLD_BOUND: f64 = 2.0;

/// `gcs run` of `config` with vehicles 1 and 2 on one udpin socket, outputs in `dir/out`:
/// the process and its port.
fn station(dir: &Path, config: &Path) -> (Proc, u16) {
    std::fs::create_dir_all(dir).expect("run folder");
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["run", "--quiet", "--json", "--wait", "30", "--config"])
        .arg(config)
        .arg("--out")
        .arg(dir.join("out"))
        .args(["--vehicle", "1=udpin:127.0.0.1:0"])
        .args(["--vehicle", "2=udpin:127.0.0.1:0"]);
    let log = dir.join("gcs.log");
    let p = Proc::spawn("gcs run", cmd, &log);
    let ready = common::wait_for_line_in_file(&log, "READY", Duration::from_secs(30));
    (p, common::port_of(&field(&ready, "endpoints")))
}

/// The first line of `events.log` in `dir/out` containing `text`, waiting at most `timeout`.
fn wait_for_event(dir: &Path, text: &str, timeout: Duration) -> Option<String> {
    let path = dir.join("out/events.log");
    let start = Instant::now();
    while start.elapsed() < timeout {
        if let Ok(log) = std::fs::read_to_string(&path) {
            if let Some(l) = log.lines().find(|l| l.contains(text)) {
                return Some(l.to_string());
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    None
}

/// A summary's formation RMS after the switch window.
fn after_switch(summary: &serde_json::Value) -> f64 {
    summary["predictors"]["robust"]["formation_rms_after_switch"]
        .as_f64()
        .unwrap_or_else(|| panic!("no formation_rms_after_switch in {summary}"))
}

/// The station, its link, the leader and a fresh PX4 for one run of `config` in `dir`.
struct Run {
    gcs: Proc,
    link: Proc,
    leader: Proc,
    px4: Px4,
    /// The port PX4 sends its ground-station link to (the link emulator's vehicle side).
    link_port: u16,
    /// When PX4 started, on the station's clock [s].
    px4_at: f64,
}

fn start_run(firmware: &Path, dir: &Path, config: &Path) -> Run {
    let started = Instant::now();
    let (gcs, port) = station(dir, config);
    let station_addr = format!("udpout:127.0.0.1:{port}");
    let (link, link_end) = link_emu(
        &station_addr,
        "udpin:127.0.0.1:0",
        dir,
        "link",
        &["--delay-down", &DELAY.to_string()],
    );
    let link_port = common::port_of(&link_end);
    let leader = vehicle(1, &station_addr, dir, &[]);
    let home = offset_geodetic(HOME, FOLLOWER_AT[0], FOLLOWER_AT[1]);
    let px4 = Px4::start(
        firmware,
        dir,
        &Px4Spec {
            sysid: 2,
            home,
            gcs_port: link_port,
            params: Vec::new(),
        },
    );
    let px4_at = px4.started.duration_since(started).as_secs_f64();
    Run {
        gcs,
        link,
        leader,
        px4,
        link_port,
        px4_at,
    }
}

/// `gcs simulate --network` of `config`: its formation RMS after the switch.
fn profile(config: &Path, out: &Path) -> f64 {
    let mut sim = Command::new(bin("gcs"));
    sim.arg("simulate")
        .arg(config)
        .args(["--network", "--json", "--out"])
        .arg(out);
    let run = run_with_timeout(sim, Duration::from_secs(300));
    assert!(
        run.status.success(),
        "gcs simulate --network: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    after_switch(&serde_json::from_slice(&run.stdout).expect("summary JSON"))
}

/// The profile's heading wander is drawn from a generator seeded by the follower's system
/// id: these ids give the spread of what the profile predicts.
const SEEDS: [u8; 6] = [2, 3, 4, 5, 6, 7];

/// [`profile`] of `text` with its follower's system id set to each of [`SEEDS`] in turn (the
/// first is the scenario's own), in `dir`: the formation RMS after the switch of each.
fn profile_spread(text: &str, dir: &Path) -> Vec<f64> {
    let runs: Vec<f64> = SEEDS
        .iter()
        .map(|id| {
            let config = dir.join(format!("seed-{id}.toml"));
            let seeded = text.replacen("system_id = 2\n", &format!("system_id = {id}\n"), 1);
            assert!(seeded.contains(&format!("system_id = {id}\n")));
            std::fs::write(&config, seeded).expect("seeded scenario");
            profile(&config, &dir.join(format!("simulate-seed-{id}")))
        })
        .collect();
    eprintln!("the px4 profile over system ids {SEEDS:?}: {runs:.3?}");
    runs
}

/// The pooled formation RMS of the rows at or after `from` in `dir/out/formation.csv`.
fn rms_from_csv(dir: &Path, from: f64) -> f64 {
    let rows = common::formation_rows_if_any(&dir.join("out/formation.csv"));
    let e: Vec<f64> = rows
        .iter()
        .filter(|(t, _)| *t >= from)
        .flat_map(|(_, e)| e.iter().copied())
        .collect();
    assert!(!e.is_empty(), "no formation rows after {from} s");
    (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt()
}

#[test]
fn px4_sih_rover_follows_in_offboard_and_holds_when_the_station_dies() {
    let test = "px4_sih_rover_follows_in_offboard_and_holds_when_the_station_dies";
    let Some(firmware) = px4_or_skip(test) else {
        return;
    };
    let dir = scratch("firmware-px4");
    let config = root().join("configs/px4-rover.toml");
    let text = std::fs::read_to_string(&config).expect("configs/px4-rover.toml");
    assert!(
        text.contains("home = [-35.363261, 149.165230, 584.0]")
            && text.contains("initial = [-1.5, 1.5, 0.0, 0.0, 0.0]")
            && text.contains("delay = 0.4")
            && text.contains("duration = 40.0")
            && text.contains("after_switch_from = 20.0"),
        "the test places PX4's home at the follower's initial position in the scenario"
    );
    let plain_config = dir.join("px4-rover-no-lead.toml");
    std::fs::write(
        &plain_config,
        text.replacen(
            "autopilot = \"px4\"",
            "autopilot = \"px4\"\npx4_lead = false",
            1,
        ),
    )
    .expect("scenario without the lead");
    let profile_plain = profile(&plain_config, &dir.join("simulate-no-lead"));
    let spread = profile_spread(&text, &dir);
    let profile_led = spread[0];
    let led_lo = spread.iter().copied().fold(f64::INFINITY, f64::min);
    let led_hi = spread.iter().copied().fold(0.0, f64::max);

    // Part 1: the law, the slot itself sent.
    let run1 = dir.join("no-lead");
    let mut run = start_run(&firmware, &run1, &plain_config);
    let status = run.gcs.wait(Duration::from_secs(180));
    assert!(run.px4.running(), "PX4 died; see {}", run.px4.dir.display());
    let status = status.unwrap_or_else(|| panic!("gcs run did not end; see {}", run1.display()));
    let code = status.code();
    assert!(
        matches!(code, Some(0) | Some(3)),
        "gcs run exited with {status}; see {}",
        run1.display()
    );
    let vehicles = read_json(&run1.join("out/vehicles.json"));
    let px4_json = &vehicles["vehicles"]["2"];
    let command = &px4_json["command"];
    assert_eq!(
        command["phase"], "ready",
        "PX4 was not armed in OFFBOARD: {command}"
    );
    let armed_after_boot = command["ready_at"].as_f64().expect("ready_at") - run.px4_at;
    let set = &px4_json["failsafe"]["set"];
    assert!(
        set.as_array().is_some_and(|s| s
            .iter()
            .any(|x| x[0] == "COM_OBL_RC_ACT" && x[2].as_f64() == Some(5.0))),
        "the station set COM_OBL_RC_ACT to Hold: {}",
        px4_json["failsafe"]
    );
    let lag = px4_json["lag"]["max"].as_f64().unwrap_or(f64::NAN);
    let firmware_plain = after_switch(&read_json(&run1.join("out/summary.json")));
    let ratio = firmware_plain / profile_plain;
    eprintln!(
        "PX4 SIH rover, slot sent as it is: armed in OFFBOARD {armed_after_boot:.1} s after PX4 \
         started ({} tries); formation RMS after the switch {firmware_plain:.3} m, the px4 \
         profile (gcs simulate --network) {profile_plain:.3} m, ratio {ratio:.2}; vehicle lag \
         max {:.0} ms, gcs run exit {code:?}",
        command["attempts"],
        lag * 1e3
    );
    if ran_in_real_time(&run1.join("out/telemetry.tlog"), 2, "PX4, the slot itself") {
        assert!(
            (1.0 / 1.2..=1.2).contains(&ratio),
            "formation error {firmware_plain:.3} m on the firmware, {profile_plain:.3} m on \
             the profile: not within 1.2x"
        );
    }
    drop(run);

    // Part 2: with the lead, then the failsafe.
    let run2 = dir.join("lead");
    let mut run = start_run(&firmware, &run2, &config);
    let armed = wait_for_event(
        &run2,
        "command sysid=2 armed in its mode",
        Duration::from_secs(60),
    );
    assert!(
        armed.is_some(),
        "the station never had PX4 in OFFBOARD; see {}",
        run2.display()
    );
    common::wait_for_scenario_time(
        &run2.join("out/formation.csv"),
        38.0,
        Duration::from_secs(90),
    );
    let firmware_led = rms_from_csv(&run2, 20.0);
    eprintln!(
        "PX4 SIH rover, position led by its braking distance: formation RMS after the switch \
         {firmware_led:.3} m, the px4 profile {profile_led:.3} m (ratio {:.2}; over its seeds \
         {led_lo:.3}-{led_hi:.3} m; without the lead {firmware_plain:.3} m)",
        firmware_led / profile_led
    );
    assert!(
        profile_led < 0.5 * profile_plain,
        "the lead does not hold the slot on the profile: {profile_led:.3} m"
    );
    if ran_in_real_time(&run2.join("out/telemetry.tlog"), 2, "PX4, led") {
        assert!(
            firmware_led < 0.5 * firmware_plain,
            "the lead does not hold the slot on the firmware: {firmware_led:.3} m"
        );
        // The firmware's error is its estimator's heading, which differs from run to run
        // (0.059-0.083 m over the runs measured), and so does the profile's draw of it: the
        // firmware's run must be within 1.2x of what the profile gives for one of its seeds.
        assert!(
            (led_lo / 1.2..=led_hi * 1.2).contains(&firmware_led),
            "formation error {firmware_led:.3} m on the firmware, {led_lo:.3}-{led_hi:.3} m \
             on the profile over its seeds: not within 1.2x"
        );
    }
    run.gcs.signal(libc::SIGKILL);
    let killed = Instant::now();
    let _ = run.gcs.wait(Duration::from_secs(5));
    // The setpoints still in the link land; then its port is ours.
    std::thread::sleep(Duration::from_secs_f64(DELAY + 0.1));
    drop(run.link);
    let socket =
        std::net::UdpSocket::bind(("127.0.0.1", run.link_port)).expect("the station's port");
    let hold = modes::custom_mode(modes::MAIN_AUTO, modes::SUB_AUTO_LOITER);
    let seen = heartbeats_until(&socket, 2, killed, Duration::from_secs(10), |mode, _| {
        mode == hold
    });
    let Some(&(held_at, _, armed_then)) = seen.iter().find(|(_, mode, _)| *mode == hold) else {
        panic!("PX4 never held after the station was killed: {seen:?}")
    };
    let after = heartbeats_until(&socket, 2, killed, Duration::from_secs(4), |_, _| false);
    let stayed = after.iter().all(|(_, m, a)| *m == hold && *a);
    eprintln!(
        "PX4 failsafe: AUTO.LOITER shown {held_at:.2} s after the station's SIGKILL \
         (COM_OF_LOSS_T {OFFBOARD_LOSS} s + {DELAY} s in flight), armed {armed_then}; then {} \
         heartbeats over 4 s, all AUTO.LOITER and armed: {stayed}",
        after.len()
    );
    assert!(
        held_at <= OFFBOARD_LOSS + DELAY + HOLD_BOUND,
        "Hold came {held_at:.2} s after the kill"
    );
    assert!(armed_then, "disarmed in Hold");
    assert!(
        after.len() >= 3 && stayed,
        "it did not stay armed in Hold: {after:?}"
    );
    drop(run.leader);
    drop(run.px4);
}
