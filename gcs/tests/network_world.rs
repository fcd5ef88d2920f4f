//! The logic of the networked system, tested in the network world on virtual time: the real
//! ground-station driver, the real vehicle nodes and the link emulator's fault core,
//! exchanging real MAVLink 2 frames, deterministically and without sleeping. Links that
//! lose, burst, jitter, duplicate, reorder, corrupt and cut; a leader that dies; followers
//! that join late and restart; forged, replayed and foreign frames aimed at a follower.

mod common;
use common::{command, formation_rows};
use gcs::netsim::{LinkFaults, NetWorld, NetWorldConfig, NetWorldOutcome, EPOCH_UNIX_MICROS};
use link_emu::link::{FaultConfig, GilbertElliott, Outage};
use proto::contract::{TargetSetpoint, VehicleMode, VehicleTelemetry};
use proto::frame::encode_v2;
use proto::signing::{Signer, SigningKey};
use proto::tlog::TlogReader;
use station::{PredictorKind, Scenario};
use std::path::{Path, PathBuf};
use std::time::Duration;

fn secs(s: f64) -> Duration {
    Duration::from_secs_f64(s)
}

/// A world of `cfg` run to `t` seconds of virtual time.
fn world_at(cfg: &NetWorldConfig, t: f64) -> NetWorld {
    let mut world = NetWorld::new(cfg).unwrap();
    world.run_until(secs(t)).unwrap();
    world
}

/// The paper scenario cut to `duration` seconds.
fn paper(duration: f64) -> Scenario {
    let mut s = Scenario::paper();
    s.steps = (duration / s.dt).round() as usize;
    s
}

fn config(name: &str, scenario: Scenario, follower_links: Vec<LinkFaults>) -> NetWorldConfig {
    common::net_config(
        common::scratch("world", name),
        scenario,
        PredictorKind::Robust,
        follower_links,
    )
}

/// Station times of the event-log lines that end with `what`.
fn event_times(dir: &Path, what: &str) -> Vec<f64> {
    common::event_times(dir, |l| l.ends_with(what))
}

/// Station times of the event-log lines that contain `what`.
fn events_with(dir: &Path, what: &str) -> Vec<f64> {
    common::event_times(dir, |l| l.contains(what))
}

/// Each follower's worst formation error over `from <= t`, and over how many rows.
fn worst_since(dir: &Path, from: f64) -> ([f64; 2], usize) {
    let rows: Vec<_> = formation_rows(dir)
        .into_iter()
        .filter(|(t, _)| *t >= from)
        .collect();
    let worst = |i: usize| rows.iter().map(|(_, e)| e[i]).fold(0.0, f64::max);
    ([worst(0), worst(1)], rows.len())
}

/// The scenario time of station time `now` (the run begins at station time 0, t = -r).
fn scenario_t(now: f64) -> f64 {
    now - 0.4
}

struct Case {
    name: &'static str,
    faults: FaultConfig,
    follower3_outage: bool,
    /// Bound on the formation error once formed, outside the switch transient [m].
    bound: f64,
}

/// The faults hit from 5 s to 19 s of the link's clock; the outage cuts follower 3 at 19-21 s.
fn cases() -> Vec<Case> {
    let window = Some(Outage {
        start: secs(5.0),
        end: secs(19.0),
    });
    let f = |faults: FaultConfig| FaultConfig {
        active: window,
        ..faults
    };
    let case = |name, faults, bound| Case {
        name,
        faults,
        follower3_outage: false,
        bound,
    };
    vec![
        case("no fault (baseline)", FaultConfig::default(), 0.06),
        case(
            "loss 10%",
            f(FaultConfig {
                loss: 10.0,
                ..Default::default()
            }),
            0.06,
        ),
        case(
            "loss 30%",
            f(FaultConfig {
                loss: 30.0,
                ..Default::default()
            }),
            0.06,
        ),
        case(
            "bursty loss (GE p=5% r=30%)",
            f(FaultConfig {
                gilbert_elliott: Some(GilbertElliott {
                    p: 5.0,
                    r: 30.0,
                    loss_bad: 100.0,
                    loss_good: 0.0,
                }),
                ..Default::default()
            }),
            0.06,
        ),
        case(
            "jitter 50 ms, order kept",
            f(FaultConfig {
                jitter: secs(0.05),
                ..Default::default()
            }),
            0.06,
        ),
        case(
            "duplicates 20%",
            f(FaultConfig {
                duplicate: 20.0,
                ..Default::default()
            }),
            0.06,
        ),
        // A frame that skips the delay waits at the vehicle until it is due.
        case(
            "reordering 10%",
            f(FaultConfig {
                reorder: 10.0,
                ..Default::default()
            }),
            0.06,
        ),
        case(
            "corruption 5%",
            f(FaultConfig {
                corrupt: 5.0,
                ..Default::default()
            }),
            0.06,
        ),
        Case {
            name: "2 s outage of follower 3",
            faults: FaultConfig::default(),
            follower3_outage: true,
            bound: 0.3,
        },
    ]
}

const MATRIX_DURATION: f64 = 26.0;

fn run_case(i: usize, case: &Case) -> (NetWorldOutcome, PathBuf) {
    let links = (0..2)
        .map(|f| {
            let mut down = case.faults.clone();
            if case.follower3_outage && f == 1 {
                down.outages.push(Outage {
                    start: secs(19.0),
                    end: secs(21.0),
                });
            }
            LinkFaults {
                down,
                seed: i as u64 + 1,
                ..LinkFaults::default()
            }
        })
        .collect();
    let cfg = config(&format!("fault{i}"), paper(MATRIX_DURATION), links);
    let outcome = NetWorld::simulate(&cfg).unwrap();
    (outcome, cfg.out)
}

#[test]
fn fault_matrix() {
    let cases = cases();
    let mut table = Vec::new();
    for (i, case) in cases.iter().enumerate() {
        let (o, dir) = run_case(i, case);
        let rows = formation_rows(&dir);
        assert!(rows.len() > 1000, "{}: only {} rows", case.name, rows.len());
        let outside_switch = |t: f64| t >= 4.0 && !(15.0..17.5).contains(&t);
        let (mut worst, mut end) = ([0.0_f64; 2], [0.0_f64; 2]);
        for (t, e) in &rows {
            for f in 0..2 {
                if outside_switch(*t) {
                    worst[f] = worst[f].max(e[f]);
                }
                if *t >= MATRIX_DURATION - 3.0 {
                    end[f] = end[f].max(e[f]);
                }
            }
        }
        for (f, id) in [2u8, 3].iter().enumerate() {
            assert!(
                worst[f] < case.bound,
                "{}: follower {id} error {} >= {}",
                case.name,
                worst[f],
                case.bound
            );
            assert!(
                end[f] < 0.06,
                "{}: follower {id} did not recover: {} m at the end",
                case.name,
                end[f]
            );
            // The link's books balance exactly, and the follower saw every frame the link
            // released, of which exactly the corrupted ones fail its parser.
            let l = &o.links[id];
            let d = l.down;
            assert_eq!(
                d.received + d.duplicated,
                d.released + d.dropped_random + d.dropped_burst + d.dropped_outage + l.down_pending,
                "{}: link books do not balance: {d:?}",
                case.name
            );
            let side = &o.vehicles[id];
            assert_eq!(
                side.parser.frames_ok + d.corrupted,
                d.released,
                "{}: follower {id} parsed {:?} of {d:?}",
                case.name,
                side.parser
            );
        }
        // The uplink is clean: the ground station dropped nothing.
        let gcs_drops: u64 = o.net.vehicles.values().map(|v| v.drops.total()).sum();
        assert_eq!(gcs_drops, 0, "{}: ground station dropped frames", case.name);
        table.push((case, o, worst, end, dir));
    }

    println!("| case | worst formation error f1 / f2 [m] | last 3 s f1 / f2 [m] | rms after switch [m] | link down (f1): released / dropped / duplicated / reordered / corrupted | valid frames f1 / f2 | early f1 / f2 | stale f1 / f2 |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
    for (case, o, worst, end, _) in &table {
        let d = o.links[&2].down;
        println!(
            "| {} | {:.3} / {:.3} | {:.3} / {:.3} | {:.4} | {} / {} / {} / {} / {} | {} / {} | {} / {} | {} / {} |",
            case.name,
            worst[0],
            worst[1],
            end[0],
            end[1],
            o.net.summary.formation_rms_after_switch,
            d.released,
            d.dropped_random + d.dropped_burst + d.dropped_outage,
            d.duplicated,
            d.reordered,
            d.corrupted,
            o.vehicles[&2].parser.frames_ok,
            o.vehicles[&3].parser.frames_ok,
            o.vehicles[&2].early,
            o.vehicles[&3].early,
            o.vehicles[&2].drops.stale,
            o.vehicles[&3].drops.stale,
        );
    }

    // Each fault happened, as configured.
    let down = |i: usize| table[i].1.links[&2].down;
    let faults = |i: usize| {
        let d = down(i);
        d.dropped_random
            + d.dropped_burst
            + d.dropped_outage
            + d.duplicated
            + d.reordered
            + d.corrupted
            + d.jittered
    };
    assert_eq!(faults(0), 0, "the baseline must be clean");
    assert!(down(1).dropped_random > 0 && down(2).dropped_random > down(1).dropped_random);
    assert!(down(3).dropped_burst > 0);
    assert!(down(4).jittered > 0);
    assert!(down(5).duplicated > 0);
    assert!(down(6).reordered > 0);
    // The setpoints that skipped the delay (the link also reorders heartbeats and TIMESYNC)
    // waited until they were due, so none of those they overtook was refused as stale.
    let reordered = &table[6].1.vehicles[&2];
    assert!(
        reordered.early > 0 && reordered.early <= down(6).reordered,
        "{reordered:?}"
    );
    assert_eq!(reordered.drops.stale, 0, "{reordered:?}");
    assert!(down(7).corrupted > 0);
    assert!(table[8].1.links[&3].down.dropped_outage > 50);

    // The outage: follower 3 coasts, holds still after 1 s without setpoints, then rejoins.
    let dir = &table[8].4;
    // The scenario time of the first `what` after `since` (None: none after).
    let first_after = |what: &str, since: f64| {
        event_times(dir, what)
            .into_iter()
            .map(scenario_t)
            .find(|t| *t > since)
    };
    let c = first_after("mode sysid=3 coasting", f64::NEG_INFINITY).expect("no coasting");
    let h = first_after("mode sysid=3 holding", c).expect("no holding after coasting");
    assert!(
        (0.8..1.1).contains(&(h - c)),
        "holding {h} should follow coasting {c} by 0.9 s"
    );
    let resumed =
        first_after("mode sysid=3 tracking", h).expect("follower 3 never resumed tracking");
    assert!(
        (1.0..3.0).contains(&(resumed - h)),
        "outage hold lasted {} s",
        resumed - h
    );
    let text = std::fs::read_to_string(dir.join("formation.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (vx, vy) = (col("f2_vx"), col("f2_vy"));
    let still = text
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|x| x.parse::<f64>().unwrap())
                .collect::<Vec<_>>()
        })
        .filter(|v| v[0] > h + 0.5 && v[0] < resumed - 0.1)
        .map(|v| v[vx].hypot(v[vy]))
        .fold(0.0, f64::max);
    assert!(still < 0.03, "follower 3 not holding still: {still} m/s");
    for (.., dir) in table {
        let _ = std::fs::remove_dir_all(dir);
    }
}

#[test]
fn same_seed_same_bytes_other_seed_other_faults() {
    let run = |name: &str, seed: u64| {
        let links = vec![
            LinkFaults {
                down: FaultConfig {
                    loss: 20.0,
                    jitter: secs(0.02),
                    ..Default::default()
                },
                seed,
                ..Default::default()
            };
            2
        ];
        let cfg = config(name, paper(6.0), links);
        NetWorld::simulate(&cfg).unwrap();
        let read = |f: &str| std::fs::read(cfg.out.join(f)).unwrap();
        let files = (
            read("telemetry.tlog"),
            read("summary.json"),
            read("formation.csv"),
        );
        let _ = std::fs::remove_dir_all(&cfg.out);
        files
    };
    let a = run("seed-a", 7);
    let b = run("seed-b", 7);
    let c = run("seed-c", 8);
    assert!(a == b, "same config and seed must give the same bytes");
    assert!(a.0 != c.0, "another seed must lose other frames");
}

#[test]
fn followers_hold_when_the_leader_dies() {
    let cfg = config("leader-dies", paper(16.0), Vec::new());
    let mut world = world_at(&cfg, 6.4);
    world.kill(1);
    world.run().unwrap();
    world.finish().unwrap();
    let dir = &cfg.out;
    let stale = *event_times(dir, "leader stale: followers get no setpoints")
        .first()
        .expect("no staleness event");
    let lost = *event_times(dir, "lost sysid=1")
        .first()
        .expect("leader never marked lost");
    // Stale 0.5 s after the kill; lost 3 s after the last heartbeat (sent up to 1 s before
    // the kill, checked once a second).
    assert!(
        (6.4 + 0.5..6.4 + 0.6).contains(&stale),
        "stale at {stale}, killed at 6.4"
    );
    assert!(
        (1.0..4.5).contains(&(lost - stale)),
        "stale at {stale}, lost at {lost}"
    );
    for id in [2, 3] {
        let hold = event_times(dir, &format!("mode sysid={id} holding"))
            .into_iter()
            .find(|t| *t > stale)
            .unwrap_or_else(|| panic!("follower {id} never held"));
        // Its last setpoint was sent at the staleness and lands r later; it holds 1 s after.
        assert!(
            hold - stale < 2.0,
            "follower {id} held only {} s after the leader went stale",
            hold - stale
        );
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn late_and_restarted_followers_are_picked_up() {
    let mut cfg = config("restart", paper(24.0), Vec::new());
    // Start after 1 s whoever is there: follower 3 joins late.
    cfg.driver.wait = 1.0;
    let mut world = NetWorld::new(&cfg).unwrap();
    world.kill(3);
    world.run_until(secs(4.0)).unwrap();
    world.restart(3);
    world.run_until(secs(9.0)).unwrap();
    // Follower 2 crashes and comes back as a new process (clock from zero).
    world.kill(2);
    world.run_until(secs(9.5)).unwrap();
    world.restart(2);
    world.run().unwrap();
    world.finish().unwrap();
    let dir = &cfg.out;
    let begin = event_times(dir, "begin predictor=robust");
    assert_eq!(begin.len(), 1);
    assert!((1.0..1.01).contains(&begin[0]), "began at {}", begin[0]);
    assert!(!event_times(dir, "joined sysid=3").is_empty());
    assert!(!event_times(dir, "restarted sysid=2").is_empty());
    // Each incarnation booted disarmed and was armed by the station: follower 2 twice.
    let armed = events_with(dir, "command sysid=2 armed in FORMATION");
    assert!(armed.len() == 2 && armed[1] > 9.5, "{armed:?}");
    assert_eq!(
        events_with(dir, "command sysid=3 armed in FORMATION").len(),
        1
    );
    // The log is whole through the crash and the restart.
    let mut reader = TlogReader::open(dir.join("telemetry.tlog")).unwrap();
    let frames = reader.by_ref().map_while(Result::ok).count();
    assert!(!reader.truncated() && frames > 10_000, "{frames} frames");
    // Both rejoin: over the last 3 s both sit in their slots.
    let (worst, rows) = worst_since(dir, 21.0);
    assert!(rows > 100);
    for (i, worst) in worst.iter().enumerate() {
        assert!(*worst < 0.08, "follower {} not back: {worst} m", i + 1);
    }
    let _ = std::fs::remove_dir_all(dir);
}

const ATTACK: usize = 1000;

/// A setpoint for follower 2 that would pull it 5 m away.
fn lure() -> proto::MavMessage {
    TargetSetpoint {
        time_of_validity_ms: 4_000_000_000,
        target_system: 2,
        position: [5.0, -5.0],
        velocity: [0.0, 0.0],
    }
    .encode()
}

/// Worst formation error of follower 2 once formed, outside the switch transient.
fn worst_f2(dir: &Path) -> f64 {
    formation_rows(dir)
        .iter()
        .filter(|(t, _)| *t >= 4.0 && !(15.0..17.5).contains(t))
        .map(|(_, e)| e[0])
        .fold(0.0, f64::max)
}

#[test]
fn signed_follower_refuses_and_counts_every_forged_setpoint() {
    let key = SigningKey::from_passphrase("formation attack test");
    let mut cfg = config("attack-signed", paper(20.0), Vec::new());
    cfg.driver.signing_key = Some(key.clone());
    let mut world = world_at(&cfg, 4.5);
    let t0 = EPOCH_UNIX_MICROS + world.now().as_micros() as u64;
    let mut wrong = Signer::new(SigningKey::from_passphrase("attacker"), 0);
    for i in 0..ATTACK {
        world.deliver_to_vehicle(2, &encode_v2(&lure(), 255, 190, i as u8));
        world.deliver_to_vehicle(2, &wrong.encode_signed(&lure(), 255, 190, 0, t0));
        world
            .run_until(world.now() + Duration::from_micros(500))
            .unwrap();
    }
    // Replays of genuine frames it has already received (sent more than r ago), captured
    // from the ground station's own log (written up to its last once-a-second flush).
    let now_unix = EPOCH_UNIX_MICROS + world.now().as_micros() as u64;
    let genuine: Vec<Vec<u8>> = TlogReader::open(cfg.out.join("telemetry.tlog"))
        .unwrap()
        .map_while(Result::ok)
        .filter(|rec| rec.unix_micros + 500_000 <= now_unix)
        .map(|rec| rec.frame)
        .filter(|f| f.sysid() == 255 && f.target_system() == 2 && f.is_signed())
        .map(|f| f.into_bytes())
        .collect();
    assert!(genuine.len() > 100, "only {} genuine frames", genuine.len());
    for g in genuine.iter().cycle().take(ATTACK) {
        world.deliver_to_vehicle(2, g);
    }
    // MAVLink 1 cannot be signed.
    for i in 0..ATTACK {
        world.deliver_to_vehicle(2, &mavlink_v1(&lure(), i as u8));
    }
    world.run().unwrap();
    let o = world.finish().unwrap();
    let d = o.vehicles[&2].drops;
    let n = ATTACK as u64;
    assert_eq!(
        (
            d.signature.unsigned,
            d.signature.bad_signature,
            d.signature.replay,
            d.signature.mavlink1,
            d.wrong_sender
        ),
        (n, n, n, n, 0),
        "{d:?}"
    );
    let worst = worst_f2(&cfg.out);
    assert!(
        worst < 0.06,
        "the formation moved: follower 2 off by {worst} m"
    );
    let _ = std::fs::remove_dir_all(&cfg.out);
}

/// `msg` as a MAVLink 1 frame from the ground station's ids.
fn mavlink_v1(msg: &proto::MavMessage, seq: u8) -> Vec<u8> {
    let mut buf = Vec::new();
    let header = mavlink::MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: seq,
    };
    mavlink::write_v1_msg(&mut buf, header, msg).unwrap();
    buf
}

#[test]
fn unsigned_follower_refuses_setpoints_from_another_system_id() {
    let cfg = config("attack-wrongid", paper(20.0), Vec::new());
    let mut world = world_at(&cfg, 4.5);
    for i in 0..ATTACK {
        world.deliver_to_vehicle(2, &encode_v2(&lure(), 254, 190, i as u8));
        world
            .run_until(world.now() + Duration::from_micros(500))
            .unwrap();
    }
    world.run().unwrap();
    let o = world.finish().unwrap();
    assert_eq!(o.vehicles[&2].drops.wrong_sender, ATTACK as u64);
    let worst = worst_f2(&cfg.out);
    assert!(
        worst < 0.06,
        "the formation moved: follower 2 off by {worst} m"
    );
    let _ = std::fs::remove_dir_all(&cfg.out);
}

/// The signed frames the ground station sent in `[from, to)` (virtual seconds), read back
/// from its own tlog: what an attacker on its network could capture.
fn captured(world: &mut NetWorld, dir: &Path, from: f64, to: f64) -> Vec<proto::frame::RawFrame> {
    world.flush().unwrap();
    let at = |s: f64| EPOCH_UNIX_MICROS + (s * 1e6) as u64;
    TlogReader::open(dir.join("telemetry.tlog"))
        .unwrap()
        .map_while(Result::ok)
        .filter(|r| (at(from)..at(to)).contains(&r.unix_micros))
        .map(|r| r.frame)
        .filter(|f| f.sysid() == 255 && f.is_signed())
        .collect()
}

/// The attacker of the signing tests: from 5 s to 10 s, every `every` seconds, it hands
/// follower 2 what the ground station signed in the last `every` seconds on the signing links
/// `keep` selects. Returns the frames it handed over.
fn resend_to_follower_2(
    world: &mut NetWorld,
    dir: &Path,
    every: f64,
    keep: impl Fn(u8) -> bool,
) -> usize {
    world.run_until(secs(5.0)).unwrap();
    let mut sent = 0;
    while world.now() < secs(10.0) {
        let now = world.now().as_secs_f64();
        for f in captured(world, dir, now - every, now) {
            if f.signature().is_some_and(|s| keep(s.link_id)) {
                world.deliver_to_vehicle(2, f.bytes());
                sent += 1;
            }
        }
        world.run_until(world.now() + secs(every)).unwrap();
    }
    sent
}

fn signed(name: &str, duration: f64) -> NetWorldConfig {
    let mut cfg = config(name, paper(duration), Vec::new());
    cfg.driver.signing_key = Some(SigningKey::from_passphrase("formation attack test"));
    cfg
}

/// Follower 2's worst formation error in the attacked run `attacked` stays within 1.5x of the
/// clean run's; both folders are removed.
fn holds_as_in_the_clean_run(attacked: &Path, clean: &Path) {
    let (worst, clean_worst) = (worst_f2(attacked), worst_f2(clean));
    assert!(
        worst < 1.5 * clean_worst,
        "follower 2 off by {worst} m, clean {clean_worst} m"
    );
    let _ = std::fs::remove_dir_all(attacked);
    let _ = std::fs::remove_dir_all(clean);
}

/// A signed 14 s run attacked by [`resend_to_follower_2`], and the same run clean.
struct Resent {
    /// The frames the attacker handed over.
    sent: usize,
    attacked: NetWorldOutcome,
    clean: NetWorldOutcome,
    attacked_dir: PathBuf,
    clean_dir: PathBuf,
}

/// The signed 14 s run `name`, clean and attacked by [`resend_to_follower_2`] with `every`
/// and `keep`.
fn resent(name: &str, every: f64, keep: impl Fn(u8) -> bool) -> Resent {
    let clean_cfg = signed(&format!("{name}-clean"), 14.0);
    let clean = NetWorld::simulate(&clean_cfg).unwrap();
    let cfg = signed(name, 14.0);
    let mut world = NetWorld::new(&cfg).unwrap();
    let sent = resend_to_follower_2(&mut world, &cfg.out, every, keep);
    world.run().unwrap();
    Resent {
        sent,
        attacked: world.finish().unwrap(),
        clean,
        attacked_dir: cfg.out,
        clean_dir: clean_cfg.out,
    }
}

#[test]
fn genuine_frames_for_others_replayed_early_do_not_lock_a_follower_out() {
    // From 5 s to 10 s, every 100 ms, the attacker resends to follower 2 everything the
    // ground station signed in the last 100 ms for the others (their setpoints and their
    // copies of the broadcasts): newer than follower 2's own setpoints, which are still
    // 0.4 s on their way.
    let r = resent("poison", 0.1, |link| link != 2);
    assert!(r.sent > 500, "only {} frames replayed", r.sent);
    let d = r.attacked.vehicles[&2].drops;
    assert!(d.not_for_us > 300, "{d:?}");
    // No genuine setpoint of its own was refused: it took exactly as many as without the
    // attack, and holds its slot as well.
    assert_eq!(
        r.attacked.vehicles[&2].setpoints, r.clean.vehicles[&2].setpoints,
        "{d:?}"
    );
    assert_eq!(d.stale, 0, "{d:?}");
    holds_as_in_the_clean_run(&r.attacked_dir, &r.clean_dir);
}

#[test]
fn a_followers_own_frames_resent_early_wait_until_they_are_due() {
    // From 5 s to 10 s the attacker, on the ground station's side of the delayed link, hands
    // follower 2 each of its own signed frames as soon as it is sent: 0.4 s ahead of the
    // genuine copy. Taken on arrival, they would put it 0.4 s ahead of its slot.
    let r = resent("early-own", 0.01, |link| link == 2);
    assert!(r.sent > 250, "only {} frames resent", r.sent);
    let v = &r.attacked.vehicles[&2];
    // The early copies waited for their time; the genuine frames that came after them are
    // their duplicates. Every setpoint was taken once, none refused as stale.
    assert!(v.early > 200, "early {}", v.early);
    assert!(v.drops.signature.replay > 200, "{:?}", v.drops);
    assert_eq!(v.setpoints, r.clean.vehicles[&2].setpoints, "{:?}", v.drops);
    assert_eq!(v.drops.stale, 0, "{:?}", v.drops);
    holds_as_in_the_clean_run(&r.attacked_dir, &r.clean_dir);
}

#[test]
fn a_restarted_follower_refuses_frames_recorded_before_it_started() {
    let cfg = signed("restart-replay", 20.0);
    let mut world = world_at(&cfg, 12.0);
    // Its own genuine setpoints from 8-10 s ago, as a recorded tlog holds them.
    let old: Vec<_> = captured(&mut world, &cfg.out, 2.0, 4.0)
        .into_iter()
        .filter(|f| f.target_system() == 2)
        .collect();
    assert!(old.len() > 50, "{} recorded setpoints", old.len());
    world.restart(2);
    for f in &old {
        world.deliver_to_vehicle(2, f.bytes());
    }
    let node = world.vehicle(2).unwrap();
    assert_eq!(node.setpoints(), 0, "a replayed setpoint was obeyed");
    assert_eq!(node.drops().signature.too_old, old.len() as u64);
    // The genuine ones that follow are taken: it is back in its slot by the end.
    world.run().unwrap();
    world.finish().unwrap();
    let end = worst_since(&cfg.out, 17.0).0[0];
    assert!(end < 0.08, "follower 2 not back in its slot: {end} m");
    let _ = std::fs::remove_dir_all(&cfg.out);
}

#[test]
fn one_setpoint_from_the_far_future_cannot_pin_a_follower() {
    let clean_cfg = config("future-clean", paper(14.0), Vec::new());
    NetWorld::simulate(&clean_cfg).unwrap();
    let cfg = config("future", paper(14.0), Vec::new());
    let mut world = world_at(&cfg, 5.0);
    // Unsigned, from the ground station's id, dated 4e9 ms: it would drive follower 2 to
    // (5, -5) and make every genuine setpoint after it look stale.
    world.deliver_to_vehicle(2, &encode_v2(&lure(), 255, 190, 0));
    world.run().unwrap();
    let o = world.finish().unwrap();
    let d = o.vehicles[&2].drops;
    assert_eq!((d.future, d.stale), (1, 0), "{d:?}");
    holds_as_in_the_clean_run(&cfg.out, &clean_cfg.out);
}

#[test]
fn after_a_ground_station_restart_every_vehicle_tracks_again_within_a_second() {
    let cfg = signed("gcs-restart", 30.0);
    let mut world = world_at(&cfg, 12.0);
    // kill -9 and a new process at once: its clock starts from zero, 12 s behind the old one.
    let out = cfg.out.join("restarted");
    world.restart_station(&out).unwrap();
    let restart = world.now();
    // It begins once every vehicle's heartbeat came in (within a second); the followers'
    // first setpoints land r after that.
    while !world.driver().station().begun() {
        assert!(
            world.now() < restart + secs(2.0),
            "the new station never began"
        );
        world.run_until(world.now() + secs(0.01)).unwrap();
    }
    let landed = world.now() + secs(0.4);
    world.run_until(landed + secs(1.0)).unwrap();
    for id in [1u8, 2, 3] {
        let v = world.vehicle(id).unwrap();
        assert_eq!(v.mode(), VehicleMode::Tracking, "vehicle {id}");
        assert_eq!(v.gcs_restarts(), 1, "vehicle {id}");
    }
    world.run_until(landed + secs(8.0)).unwrap();
    let o = world.finish().unwrap();
    // Back in formation under the new station, refusing none of its setpoints as stale: its
    // first signed SYSTEM_TIME, whose clock went back, announced the restart. (Unsigned, the
    // vehicles tell it from 25 stale setpoints in a row: tests/tests/crash.rs.)
    for id in [1u8, 2, 3] {
        let d = o.vehicles[&id].drops;
        assert_eq!(d.stale, 0, "vehicle {id}: {d:?}");
    }
    let (worst, rows) = worst_since(&out, 5.0);
    assert!(rows > 100);
    for (i, worst) in worst.iter().enumerate() {
        assert!(*worst < 0.1, "follower {} not back: {worst} m", i + 1);
    }
    let _ = std::fs::remove_dir_all(&cfg.out);
}

#[test]
fn one_leader_sample_from_the_far_future_moves_no_prediction() {
    // The spoofed sample comes just before the leader falls silent, so that, if taken, it
    // would be the leader's last word for the half second until its telemetry counts stale.
    let run = |name: &str, spoof: bool| {
        let cfg = config(name, paper(10.0), Vec::new());
        let mut world = world_at(&cfg, 6.0);
        if spoof {
            // Far from the leader and dated 4e9 ms: taken, it would move the prediction
            // and make every genuine sample after it look old.
            let sample = VehicleTelemetry {
                time_boot_ms: 4_000_000_000,
                position: [19.0, 19.6],
                ..VehicleTelemetry::default()
            };
            for (seq, m) in sample.encode().iter().enumerate() {
                world
                    .deliver_to_station(1, &encode_v2(m, 1, 1, seq as u8))
                    .unwrap();
            }
        }
        world.kill(1);
        world.run().unwrap();
        let o = world.finish().unwrap();
        let _ = std::fs::remove_dir_all(&cfg.out);
        o
    };
    let clean = run("telemetry-future-clean", false);
    let attacked = run("telemetry-future", true);
    let d = attacked.net.vehicles[&1].drops;
    assert_eq!((d.future, d.stale), (4, 0), "{d:?}");
    let (a, c) = (attacked.net.summary, clean.net.summary);
    assert!(a.prediction_max < 1.5 * c.prediction_max, "{a:?} vs {c:?}");
}

/// The label of the last `mode sysid=N` event.
fn last_mode(dir: &Path, id: u8) -> String {
    let needle = format!(" mode sysid={id} ");
    common::events(dir)
        .lines()
        .rev()
        .find_map(|l| l.split_once(&needle).map(|(_, m)| m.to_string()))
        .unwrap_or_default()
}

#[test]
fn the_station_arms_the_fleet_in_formation_and_holds_it_on_finish() {
    let cfg = signed("arming", 8.0);
    let o = NetWorld::simulate(&cfg).unwrap();
    let dir = &cfg.out;
    // Every vehicle boots disarmed in HOLD and is armed by command, signed on its stream:
    // the leader at once, the followers after their 0.4 s downlink; the first try does it.
    for (id, bound) in [(1u8, 0.05), (2, 0.45), (3, 0.45)] {
        let ready = events_with(
            dir,
            &format!("command sysid={id} armed in FORMATION after 1 tries"),
        );
        assert_eq!(ready.len(), 1, "vehicle {id}");
        assert!(ready[0] < bound, "vehicle {id} armed at {} s", ready[0]);
        let c = command(&o, id);
        assert_eq!((c.sessions, c.attempts), (1, 1), "vehicle {id}: {c:?}");
    }
    // The formation begins once the fleet is up; the commands go ahead of the first setpoints
    // on each link, so those land on armed followers: none was refused or wasted.
    let begin = events_with(dir, "begin predictor=robust")[0];
    assert!(begin < 0.01, "began at {begin}");
    for id in [2u8, 3] {
        let tracking = events_with(dir, &format!("mode sysid={id} tracking"))[0];
        assert!(
            (0.4..0.41).contains(&tracking),
            "vehicle {id} tracking at {tracking}"
        );
    }
    for id in [2u8, 3] {
        assert_eq!(
            o.vehicles[&id].drops,
            vehicle_sim::inbox::DropCounters::default(),
            "{:?}",
            o.vehicles[&id].drops
        );
    }
    // On finish every vehicle is put in HOLD and acknowledges it, within the bound.
    let exit = events_with(dir, "exit: HOLD to every vehicle")[0];
    for id in [1u8, 2, 3] {
        let acked = events_with(dir, &format!("command sysid={id} exit HOLD acknowledged"));
        assert!(
            acked.len() == 1 && acked[0] - exit < 1.0,
            "vehicle {id}: exit at {exit}, {acked:?}"
        );
        assert_eq!(last_mode(dir, id), "hold", "vehicle {id}");
        assert_eq!(
            command(&o, id).exit,
            Some(station::commander::ExitResult::Accepted)
        );
    }
    let _ = std::fs::remove_dir_all(dir);
}

/// DO_SET_MODE HOLD from a tool on the forward path (MAVProxy's ids, 255:230).
fn operator_hold(target: u8) -> Vec<u8> {
    encode_v2(&hold_command(target), 255, 230, 0)
}

/// MAV_CMD_DO_SET_MODE HOLD for `target`, as MAVProxy's `mode HOLD` sends it.
fn hold_command(target: u8) -> proto::MavMessage {
    use proto::dialect::{MavCmd, COMMAND_LONG_DATA};
    proto::MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_DO_SET_MODE,
        param1: 1.0,
        param2: 4.0,
        target_system: target,
        target_component: 1,
        ..COMMAND_LONG_DATA::default()
    })
}

#[test]
fn an_operator_who_puts_a_follower_in_hold_is_reported_and_not_fought() {
    let cfg = config("operator", paper(14.0), Vec::new());
    let mut world = world_at(&cfg, 6.0);
    world.deliver_from_tool(&operator_hold(2)).unwrap();
    // A setpoint from the tool goes nowhere.
    world
        .deliver_from_tool(&encode_v2(&lure(), 255, 230, 1))
        .unwrap();
    world.run_until(secs(13.0)).unwrap();
    world.flush().unwrap();
    let dir = &cfg.out;
    let reported = events_with(dir, "command sysid=2 changed by an operator to hold");
    assert_eq!(reported.len(), 1, "{reported:?}");
    assert!((6.4..6.5).contains(&reported[0]), "{reported:?}");
    // Still in HOLD at the end: the station sent it no command after the operator's.
    assert_eq!(last_mode(dir, 2), "hold");
    let commands_to_2 = TlogReader::open(dir.join("telemetry.tlog"))
        .unwrap()
        .map_while(Result::ok)
        .filter(|r| r.unix_micros >= EPOCH_UNIX_MICROS + 6_000_000)
        .filter(|r| r.frame.msgid() == 76 && r.frame.target_system() == 2)
        .map(|r| r.frame.compid())
        .collect::<Vec<_>>();
    assert_eq!(commands_to_2, vec![230], "only the operator's command");
    let o = world.finish().unwrap();
    let c = command(&o, 2);
    assert_eq!(c.phase, station::commander::Phase::Operator);
    // Follower 3 was not disturbed.
    assert_eq!(command(&o, 3).phase, station::commander::Phase::Ready);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_follower_obeying_another_ground_station_is_reported_as_not_answering() {
    let cfg = config("wrong-gcs", paper(10.0), Vec::new());
    let mut world = NetWorld::new(&cfg).unwrap();
    world.restart_with(3, |n| n.gcs_system_id = 200);
    world.run().unwrap();
    let o = world.finish().unwrap();
    let dir = &cfg.out;
    let c = command(&o, 3);
    assert_eq!(c.phase, station::commander::Phase::NoAnswer, "{c:?}");
    assert!(c.attempts >= 5 && c.last_result.is_none(), "{c:?}");
    let silent = events_with(dir, "command sysid=3 NO ANSWER to mode/arm after 5 tries");
    // Five tries 1.3 s apart, the first at once.
    assert!(
        silent.len() == 1 && (5.2..5.3).contains(&silent[0]),
        "{silent:?}"
    );
    // The others were not held up: they are in formation, it stayed disarmed.
    assert_eq!(last_mode(dir, 3), "disarmed");
    assert_eq!(command(&o, 2).phase, station::commander::Phase::Ready);
    assert!(o.vehicles[&3].drops.wrong_sender > 0);
    assert!(events_with(dir, "command sysid=3 exit HOLD NO ANSWER").len() == 1);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn with_signing_a_tool_must_sign_with_the_fleet_key() {
    let cfg = signed("tool-signing", 10.0);
    let mut world = world_at(&cfg, 5.0);
    // Unsigned, as MAVProxy sends without `signing setup`: relayed, refused by the vehicle.
    world.deliver_from_tool(&operator_hold(2)).unwrap();
    // Signed with the fleet's key on a stream of the tool's own: obeyed.
    let unix = EPOCH_UNIX_MICROS + world.now().as_micros() as u64;
    let mut tool = Signer::new(SigningKey::from_passphrase("formation attack test"), 7);
    world
        .deliver_from_tool(&tool.encode_signed(&hold_command(3), 255, 230, 1, unix))
        .unwrap();
    world.run().unwrap();
    let o = world.finish().unwrap();
    assert_eq!(o.vehicles[&2].drops.signature.unsigned, 1);
    let phase = |id: u8| command(&o, id).phase;
    assert_eq!(
        phase(2),
        station::commander::Phase::Ready,
        "the unsigned HOLD was refused"
    );
    assert_eq!(
        phase(3),
        station::commander::Phase::Operator,
        "the signed HOLD was obeyed"
    );
    let _ = std::fs::remove_dir_all(&cfg.out);
}
