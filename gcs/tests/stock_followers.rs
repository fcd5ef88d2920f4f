//! Stock followers in the network world on virtual time: the real ground-station driver
//! commanding vehicle-sim's stock ArduPilot Rover profile (`--autopilot ardupilot-rover`) over
//! the paper's 0.4 s links, as it would command a real Rover: GUIDED, then arm, velocity-only
//! targets with the follow-form correction from the followers' GLOBAL_POSITION_INT.

mod common;
use common::{command, events, first_event, formation_rows};
use gcs::netsim::{NetWorld, NetWorldConfig, NetWorldOutcome};
use proto::autopilot::Autopilot;
use station::commander::{Phase, VehicleCommand};
use station::{PredictorKind, Scenario};
use std::path::{Path, PathBuf};
use std::time::Duration;
use vehicle_sim::stock::FaultOn;

/// The paper scenario cut to `duration` seconds, its followers on ArduPilot Rover.
fn ardupilot_paper(duration: f64) -> Scenario {
    let mut s = Scenario::paper();
    s.steps = (duration / s.dt).round() as usize;
    for f in &mut s.followers {
        f.autopilot = Autopilot::ArdupilotRover;
    }
    s
}

fn config(name: &str, scenario: Scenario) -> NetWorldConfig {
    common::net_config(
        common::scratch("stock", name),
        scenario,
        PredictorKind::Robust,
        Vec::new(),
    )
}

/// The stock followers boot ready at once (`--armable-after 0`), for the tests whose
/// timeline is not about the firmware's boot.
fn ready_at_once(world: &mut NetWorld) {
    for id in [2, 3] {
        world.restart_with(id, |n| n.armable_after = Some(0.0));
    }
}

/// A run to its end: its outcome, folder and event log. The folder is removed once the test
/// is done with it, unless the test failed.
struct Run {
    o: NetWorldOutcome,
    dir: PathBuf,
    log: String,
}

/// Runs `scenario` as the test `name` to its end, after `setup` (faults, restarts, a first
/// part of the run) on the world.
fn run(name: &str, scenario: Scenario, setup: impl FnOnce(&mut NetWorld)) -> Run {
    let cfg = config(name, scenario);
    let mut world = NetWorld::new(&cfg).unwrap();
    setup(&mut world);
    world.run().unwrap();
    let o = world.finish().unwrap();
    let log = events(&cfg.out);
    Run {
        o,
        dir: cfg.out,
        log,
    }
}

impl Run {
    fn command(&self, id: u8) -> &VehicleCommand {
        command(&self.o, id)
    }

    /// Station time of the log's first line that contains `what`.
    fn first(&self, what: &str) -> f64 {
        first_event(&self.log, what)
    }

    /// The tlog's times of the SET_POSITION_TARGET_LOCAL_NED frames to `target` [s of the
    /// run].
    fn setpoint_times(&self, target: u8) -> Vec<f64> {
        proto::tlog::TlogReader::open(self.dir.join("telemetry.tlog"))
            .unwrap()
            .map_while(Result::ok)
            .filter(|r| r.frame.msgid() == 84 && r.frame.target_system() == target)
            .map(|r| (r.unix_micros - gcs::netsim::EPOCH_UNIX_MICROS) as f64 * 1e-6)
            .collect()
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// Mean and largest formation error of each follower over `from <= t`.
fn errors_after(dir: &Path, from: f64) -> Vec<(f64, f64)> {
    let rows: Vec<_> = formation_rows(dir)
        .into_iter()
        .filter(|(t, _)| *t >= from)
        .collect();
    assert!(!rows.is_empty());
    (0..rows[0].1.len())
        .map(|i| {
            let e: Vec<f64> = rows.iter().map(|(_, r)| r[i]).collect();
            (
                e.iter().sum::<f64>() / e.len() as f64,
                e.iter().cloned().fold(0.0, f64::max),
            )
        })
        .collect()
}

#[test]
fn ardupilot_rover_followers_complete_the_handshake_and_hold_the_formation() {
    let r = run("ardupilot", ardupilot_paper(40.0), |_| {});
    let log = &r.log;
    for id in [2u8, 3] {
        let c = r.command(id);
        assert_eq!(c.phase, Phase::Ready, "{c:?}\n{log}");
        assert_eq!(c.autopilot, Autopilot::ArdupilotRover);
        assert!(
            log.contains(&format!("mode sysid={id} ardupilot-rover GUIDED armed")),
            "{log}"
        );
    }
    // The profile boots as the firmware was measured to: its arming checks pass 41.1 s after
    // boot. GUIDED is taken at once; the arm answered FAILED with the firmware's reason, tried
    // again every 1.3 s (0.5 s + the 0.8 s round trip), armed within one try of the checks
    // passing, and the formation began only then.
    let c = r.command(2);
    let armable = vehicle_sim::stock::StockBoot::ARDUPILOT.armable;
    let ready = c.ready_at.expect("ready");
    assert!(
        ready > armable && ready <= armable + 1.3 + 0.8 + 0.05,
        "armed at {ready}: {c:?}"
    );
    assert_eq!(
        c.reason.as_deref(),
        Some("Arm: AHRS: not using configured AHRS type")
    );
    assert!(log.contains("command sysid=2 arm not yet: FAILED \"Arm: AHRS: waiting for home\""));
    let begin = r.first("begin predictor");
    assert!(
        begin >= ready - 1e-9 && begin < ready + 0.5,
        "{begin} {ready}"
    );
    let e = errors_after(&r.dir, 20.0);
    eprintln!("ardupilot-rover followers, formation error over t >= 20 s (mean, max) [m]: {e:?}");
    for (mean, max) in &e {
        assert!(*mean < 0.05 && *max < 0.15, "{e:?}");
    }
    assert!(
        log.contains("command sysid=2 exit HOLD acknowledged"),
        "{log}"
    );
}

#[test]
fn a_follower_that_refuses_to_arm_is_reported_and_the_other_goes_on() {
    let r = run("refuse", ardupilot_paper(30.0), |world| {
        ready_at_once(world);
        world.restart_with(3, |n| n.faults.refuse = vec![FaultOn::Arm]);
    });
    let c3 = r.command(3);
    assert_eq!(c3.phase, Phase::Refused, "{c3:?}");
    // (Its last answer is the exit's HOLD: the refusal is in the log.)
    assert!(
        r.log.contains("command sysid=3 REFUSED arm: DENIED"),
        "{}",
        r.log
    );
    assert_eq!(r.command(2).phase, Phase::Ready);
    let e = errors_after(&r.dir, 20.0);
    eprintln!("with follower 3 refusing, formation error over t >= 20 s (mean, max) [m]: {e:?}");
    assert!(e[0].0 < 0.05 && e[0].1 < 0.15, "follower 2 went on: {e:?}");
}

#[test]
fn px4_followers_get_offboard_after_the_pre_stream() {
    // The PX4 rover of `configs/px4-rover.toml` (PX4's SIH Ackermann rover: 20 kg, it cannot
    // start below a 0.78 m/s command, so not the paper's 0.2 m/s robot).
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/px4-rover.toml");
    let r = run("px4", Scenario::load(&path).unwrap(), |_| {});
    let log = &r.log;
    let c = r.command(2);
    assert_eq!(c.phase, Phase::Ready, "{c:?}\n{log}");
    assert_eq!(c.last_result.map(|a| a.result), Some("ACCEPTED"), "{c:?}");
    assert!(log.contains("mode sysid=2 px4 OFFBOARD armed"), "{log}");
    assert!(
        log.contains("failsafe sysid=2 set COM_OBL_RC_ACT 0 -> 5"),
        "{log}"
    );
    assert!(!log.contains("REFUSED"), "{log}");
    let e = errors_after(&r.dir, 20.0);
    eprintln!("px4 follower, formation error over t >= 20 s (mean, max) [m]: {e:?}");
    // Led by its braking distance, the rover settles on its slot (0.03 m measured; the slot
    // itself sent, it trails it by its braking distance, 0.4 m).
    for (mean, _) in &e {
        assert!(*mean < 0.1, "{e:?}");
    }
}

#[test]
fn a_pilot_takeover_is_reported_not_commanded_and_resumed_when_handed_back() {
    let r = run("takeover", ardupilot_paper(30.0), |world| {
        ready_at_once(world);
        world.restart_with(2, |n| {
            n.faults.takeover = Some(vehicle_sim::stock::Takeover {
                at: 10.0,
                back: Some(16.0),
            })
        });
    });
    let took = r.first("command sysid=2 changed by an operator to ardupilot-rover MANUAL");
    let back = r.first("command sysid=2 handed back");
    // The pilot acts at 10 s and 16 s of the vehicle's clock; telemetry has no delay here.
    assert!((10.0..10.5).contains(&took), "{took}");
    assert!((16.0..16.5).contains(&back), "{back}");
    assert_eq!(r.command(2).phase, Phase::Ready);
    // No setpoint reached it between the takeover and the hand-back (its own clock, from
    // the tlog: SET_POSITION_TARGET_LOCAL_NED to sysid 2).
    let stamps = r.setpoint_times(2);
    assert!(stamps.iter().any(|t| *t < took) && stamps.iter().any(|t| *t > back));
    assert!(
        !stamps.iter().any(|t| *t > took + 0.05 && *t < back),
        "setpoints sent while the pilot had it"
    );
}

#[test]
fn a_lost_leader_puts_stock_followers_in_hold_and_a_fresh_one_resumes_them() {
    let r = run("leader-lost", ardupilot_paper(30.0), |world| {
        ready_at_once(world);
        world.run_until(Duration::from_secs(10)).unwrap();
        world.kill(1);
        world.run_until(Duration::from_secs(14)).unwrap();
        world.restart(1);
    });
    let log = &r.log;
    let lost = r.first("leader stale");
    let held = r.first("command sysid=2 leader lost: commanded HOLD");
    let shown = r.first("mode sysid=2 ardupilot-rover HOLD armed");
    let fresh = r.first("leader fresh again");
    let resumed = r.first("command sysid=2 leader fresh: commanded back into its mode");
    assert!((10.0..11.0).contains(&lost) && held == lost, "{log}");
    assert!(shown > held && shown < held + 1.0, "{log}");
    assert!(fresh >= 14.0 && resumed == fresh, "{log}");
    for id in [2u8, 3] {
        assert_eq!(r.command(id).phase, Phase::Ready, "{log}");
    }
    // No setpoint went to follower 2 while it was held.
    let stamps = r.setpoint_times(2);
    assert!(
        !stamps.iter().any(|t| *t > held + 0.05 && *t < fresh),
        "setpoints while held"
    );
    assert!(
        stamps.iter().any(|t| *t > fresh + 1.0),
        "setpoints after the resume"
    );
}

#[test]
fn a_rebooted_ardupilot_follower_is_seen_at_its_first_heartbeat_and_armed_again() {
    // Armed at about 41.2 s, the scenario begins; follower 2 reboots at 60 s and comes back
    // as the firmware does: INITIALISING, no position for 8.9 s, not armable for 41.1 s.
    let r = run("reboot", ardupilot_paper(70.0), |world| {
        world.run_until(Duration::from_secs(60)).unwrap();
        world.restart(2);
    });
    let log = &r.log;
    let restarted = r.first("restarted sysid=2");
    assert!((60.0..60.1).contains(&restarted), "{log}");
    assert_eq!(
        log.matches("restarted sysid=2").count(),
        1,
        "once, not again when its positions come back: {log}"
    );
    let armed = common::event_times(&r.dir, |l| l.contains("command sysid=2 armed in its mode"));
    let armable = vehicle_sim::stock::StockBoot::ARDUPILOT.armable;
    assert_eq!(armed.len(), 2, "{log}");
    assert!(
        armed[1] > 60.0 + armable && armed[1] < 60.0 + armable + 2.2,
        "{armed:?}"
    );
    // Its failsafe was set again (a reboot of a SITL with --wipe forgets it, a real one
    // keeps it; either way it is read again).
    assert_eq!(log.matches("failsafe sysid=2 read").count(), 2, "{log}");
    assert_eq!(r.command(2).sessions, 2);
    // Follower 3 went on.
    assert_eq!(r.command(3).phase, Phase::Ready);
}

#[test]
fn a_follower_whose_heartbeat_is_another_autopilots_is_reported_and_not_taken() {
    // Follower 3 is an ArduPilot Rover in the scenario, but a PX4 answers in its name: its
    // mode numbers mean other modes, so its heartbeats are not taken, and that is said once.
    let r = run("wrong-autopilot", ardupilot_paper(12.0), |world| {
        ready_at_once(world);
        world.restart_with(3, |n| n.autopilot = Autopilot::Px4);
    });
    let log = &r.log;
    let said: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("heartbeat sysid=3 is px4's"))
        .collect();
    assert_eq!(said.len(), 1, "{log}");
    assert!(
        said[0].contains("the scenario has it as ardupilot-rover"),
        "{log}"
    );
    assert!(
        !log.contains("mode sysid=3 px4"),
        "a PX4 mode was read:\n{log}"
    );
    // The genuine ArduPilot follower went on.
    assert_eq!(r.command(2).phase, Phase::Ready);
}

#[test]
fn fenced_ardupilot_followers_take_their_fence_and_begin_without_the_upload_wait() {
    let mut s = ardupilot_paper(20.0);
    let square = vec![[-20.0, -20.0], [-20.0, 20.0], [20.0, 20.0], [20.0, -20.0]];
    s.fence = Some(station::fence::Fence::new(square, 1.0).unwrap());
    // The world delays the station's frames by r, the way up not at all.
    let round_trip = s.delay;
    assert!(round_trip > 0.0, "the paper's links are delayed");
    let plain = run("unfenced", ardupilot_paper(20.0), ready_at_once);
    let r = run("fenced", s, ready_at_once);
    let log = &r.log;
    assert!(!log.contains("fence NOT SET"), "{log}");
    for id in [2u8, 3] {
        for line in [
            "fence upload: 4 items".to_string(),
            "fence upload ACCEPTED: 4 items (4 sent)".to_string(),
            "fence FENCE_TYPE = 4 confirmed".to_string(),
            "fence FENCE_ACTION = 2 confirmed".to_string(),
            "fence FENCE_MARGIN = 1 confirmed".to_string(),
            "fence FENCE_ENABLE = 1 confirmed".to_string(),
            "fence uploaded and enabled (polygon, action Hold)".to_string(),
        ] {
            assert!(
                log.contains(&format!("mission sysid={id} {line}")),
                "{line}\n{log}"
            );
        }
        assert_eq!(r.command(id).phase, Phase::Ready, "{log}");
    }
    // Every message answered at once: the count and the 4 items, then the 4 parameters, one
    // round trip each, none sent again.
    let started = r.first("fence upload: 4 items");
    let enabled = r.first("fence uploaded and enabled");
    let took = enabled - started;
    eprintln!("fence upload and enable took {took:.3} s ({round_trip} s round trips)");
    assert!(took <= 9.0 * round_trip + 0.1, "{took}");
    // The formation begins once the fenced followers are armed, as soon after the fence as
    // the unfenced run's after its first heartbeat (GUIDED, then arm: two round trips).
    let begin = r.first("begin predictor");
    let plain_begin = plain.first("begin predictor");
    eprintln!("begin predictor: fenced {begin:.3} s, unfenced {plain_begin:.3} s");
    assert!(begin > enabled, "{begin} {enabled}");
    assert!(
        begin - plain_begin <= took + round_trip + 0.1,
        "fenced {begin}, unfenced {plain_begin}, fence took {took}"
    );
}
