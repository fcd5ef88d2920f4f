//! An external leader, not ours, in the network world on virtual time: a foreign node that
//! publishes only HEARTBEAT, GLOBAL_POSITION_INT and ATTITUDE of a rover driving a circle
//! (10 Hz, 0-50 ms jitter) leads two of our followers over a 0.4 s link through the real
//! ground-station driver; its bad samples are gated, counted and reported, and the followers
//! hold rather than chase them; predictors that need the leader's input are refused.

mod common;
use common::{events, formation_rows};
use gcs::netsim::{ForeignLeaderConfig, NetWorld, NetWorldConfig, SampleFault, StreamAnswer};
use gcs::outputs::NetOutcome;
use station::{PredictorKind, Scenario};
use std::path::{Path, PathBuf};

const PAPER: &str = station::config::PAPER_TOML;
const REFERENCE: &str = "reference = { kind = \"circle\", radius = 1.0, rate = 0.2 }";

/// The paper scenario with an external leader in place of ours, `extra` added to `[leader]`.
fn external_toml(extra: &str) -> String {
    assert!(
        PAPER.contains(REFERENCE),
        "test fixture: the paper's reference"
    );
    PAPER
        .replacen(REFERENCE, &format!("external = true\n{extra}"), 1)
        .replacen("predictor = \"robust\"", "predictor = \"kinematic\"", 1)
}

fn external(duration: f64) -> Scenario {
    let mut s = Scenario::from_toml_str(&external_toml(""), Path::new("external.toml")).unwrap();
    s.steps = (duration / s.dt).round() as usize;
    s
}

fn config(name: &str, scenario: Scenario, predictor: PredictorKind) -> NetWorldConfig {
    common::net_config(
        common::scratch("ext", name),
        scenario,
        predictor,
        Vec::new(),
    )
}

/// Runs the world with `foreign` as the leader, returning the foreign node's counters too.
fn run_external(
    name: &str,
    duration: f64,
    foreign: ForeignLeaderConfig,
) -> (NetOutcome, gcs::netsim::ForeignCounters, PathBuf) {
    let cfg = config(name, external(duration), PredictorKind::Kinematic);
    let mut w = NetWorld::with_foreign_leader(&cfg, foreign).unwrap();
    w.run().unwrap();
    let counters = w.foreign_leader().unwrap().counters;
    (w.finish().unwrap().net, counters, cfg.out)
}

/// The largest formation error of any follower over `[from, to)` [m].
fn worst_between(rows: &[(f64, Vec<f64>)], from: f64, to: f64) -> f64 {
    rows.iter()
        .filter(|(t, _)| *t >= from && *t < to)
        .flat_map(|(_, e)| e.iter().copied())
        .fold(0.0, f64::max)
}

#[test]
fn an_external_leader_is_followed_as_well_as_our_own() {
    // Ours, on the same circle, with the kinematic predictor.
    let own = config("own", Scenario::paper(), PredictorKind::Kinematic);
    let own = NetWorld::simulate(&own).unwrap().net.summary;
    let (ext, counters, dir) = run_external("ext", 30.0, ForeignLeaderConfig::default());
    let s = ext.summary;
    println!(
        "formation RMS: own leader {:.4} m, external {:.4} m (ratio {:.3}); max {:.4} / {:.4} m; \
         prediction RMS {:.4} / {:.4}",
        own.formation_rms,
        s.formation_rms,
        s.formation_rms / own.formation_rms,
        own.formation_max,
        s.formation_max,
        own.prediction_rms,
        s.prediction_rms,
    );
    // The same leader without timing jitter, for scale.
    let still = ForeignLeaderConfig {
        jitter: 0.0,
        ..ForeignLeaderConfig::default()
    };
    let (calm, _, _) = run_external("calm", 30.0, still);
    println!(
        "without jitter: formation RMS {:.4} m, prediction RMS {:.4}",
        calm.summary.formation_rms, calm.summary.prediction_rms
    );
    assert!(s.formation_rms.is_finite() && s.formation_rms > 0.0);
    assert!(
        s.formation_rms <= 1.5 * own.formation_rms,
        "external {} m vs own {} m",
        s.formation_rms,
        own.formation_rms
    );
    // It was sent neither commands nor setpoints; asked for streams, it did not answer, so
    // the ground station fell back to REQUEST_DATA_STREAM (POSITION and EXTRA1, 3 times).
    assert_eq!(
        (counters.commands, counters.setpoints),
        (0, 0),
        "{counters:?}"
    );
    assert_eq!(
        (counters.set_interval, counters.data_streams),
        (5, 6),
        "{counters:?}"
    );
    assert!(counters.samples >= 299, "{counters:?}");
    let leader = &ext.vehicles[&1];
    assert!(
        leader.command.is_none(),
        "the external leader is not commanded"
    );
    let gates = leader.gates.expect("its gates are reported");
    assert_eq!(
        (gates.teleport, gates.repeat, gates.backwards, gates.future),
        (0, 0, 0, 0),
        "a clean leader: {gates:?}"
    );
    assert!(gates.accepted >= 299, "{gates:?}");
    let log = events(&dir);
    assert!(log.contains("REQUEST_DATA_STREAM instead"), "{log}");
    assert!(!log.contains("leader stale"), "{log}");
    // The followers are ours, commanded as ever.
    for id in [2, 3] {
        let c = ext.vehicles[&id].command.as_ref().unwrap();
        assert_eq!(c.phase, station::commander::Phase::Ready, "{id}: {c:?}");
    }
}

#[test]
fn bad_samples_are_gated_counted_reported_and_followers_hold() {
    let foreign = ForeignLeaderConfig {
        faults: vec![
            SampleFault::Teleport {
                at: 5.0,
                by: [50.0, 0.0],
            },
            SampleFault::Stop { from: 7.0, to: 9.0 },
            SampleFault::Repeat {
                from: 10.5,
                to: 11.5,
            },
            SampleFault::Backwards { at: 13.0, by: 5.0 },
            // After the formation switch at 15 s has settled.
            SampleFault::Future {
                from: 18.0,
                to: 19.0,
                by: 30.0,
            },
        ],
        ..ForeignLeaderConfig::default()
    };
    let (out, counters, dir) = run_external("bad", 23.0, foreign);
    let d = out.vehicles[&1].drops;
    let g = out.vehicles[&1].gates.unwrap();
    println!("drops {d:?}\ngates {g:?}\nforeign {counters:?}");
    // One teleport, one time going back; ten repeats of the frozen sample (the first is the
    // sample itself); ten samples 30 s in the future.
    assert_eq!(g.teleport, 1, "{g:?}");
    assert_eq!(g.backwards, 1, "{g:?}");
    assert_eq!(g.repeat, 9, "{g:?}");
    assert_eq!(g.future, 10, "{g:?}");
    assert_eq!(g.reanchored, 0, "{g:?}");
    assert_eq!(
        (d.teleport, d.repeat, d.stale, d.future),
        (1, 9, 1, 10),
        "counted with the drops: {d:?}"
    );
    // Reported: in the event log, and in vehicles.json.
    let log = events(&dir);
    for what in [
        "refusing its samples: teleport",
        "refusing its samples: repeat",
        "refusing its samples: backwards",
        "refusing its samples: future",
    ] {
        assert!(log.contains(what), "{what}: {log}");
    }
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("vehicles.json")).unwrap()).unwrap();
    let gates = &doc["vehicles"]["1"]["gates"];
    assert_eq!(gates["teleport"], 1, "{doc}");
    assert_eq!(gates["future"], 10, "{doc}");
    // The stop, the repeat and the future made the leader stale: followers got no setpoints
    // and held; three stale spells, each ended by fresh samples.
    let stale = log.matches("leader stale").count();
    let fresh = log.matches("leader fresh again").count();
    assert_eq!((stale, fresh), (3, 3), "{log}");
    // The followers did not chase the teleport (50 m) nor the time that went back: the
    // formation error stayed as it was before the faults.
    let rows = formation_rows(&dir);
    let before = worst_between(&rows, 3.0, 5.0);
    for (from, to) in [(5.0, 7.0), (13.0, 14.5)] {
        let worst = worst_between(&rows, from, to);
        println!("formation error max over [{from}, {to}): {worst:.4} m (before the faults {before:.4} m)");
        assert!(
            worst < before + 0.05,
            "[{from}, {to}): {worst} m vs {before} m before"
        );
    }
    // While no sample was taken (stopped 7-9 s, frozen 10.5-11.5 s, in the future 18-19 s) the
    // leader went stale, its followers got no setpoints and held: their error grows only with
    // the leader's own travel (0.2 m/s) over the spell plus the 0.4 s it takes fresh
    // setpoints to land, and is back within 2.5 s of the leader's return.
    for (from, to) in [(7.0, 9.0), (10.5, 11.5), (18.0, 19.0)] {
        let worst = worst_between(&rows, from, to + 1.0);
        let after = worst_between(&rows, to + 2.5, to + 3.0);
        let travel = 0.2 * (to - from + 0.5 + 0.4);
        println!(
            "formation error max over [{from}, {}): {worst:.4} m (leader travel {travel:.2} m), \
             2.5 s after: {after:.4} m",
            to + 1.0
        );
        assert!(worst < before + travel + 0.1, "[{from}, {to}): {worst} m");
        assert!(
            after < before + 0.05,
            "[{from}, {to}): {after} m 2.5 s after"
        );
    }
}

#[test]
fn a_leader_that_answers_stream_requests_is_asked_for_the_rate_needed() {
    for (answer, phase, samples_above) in [
        (StreamAnswer::Accept, "done", 1000),
        (StreamAnswer::Unsupported, "fallback", 1000),
    ] {
        let foreign = ForeignLeaderConfig {
            answer,
            ..ForeignLeaderConfig::default()
        };
        let (out, counters, dir) = run_external(&format!("{answer:?}"), 30.0, foreign);
        let streams = out.vehicles[&1].streams.as_ref().unwrap();
        let doc: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("vehicles.json")).unwrap())
                .unwrap();
        assert_eq!(doc["vehicles"]["1"]["streams"]["phase"], phase, "{doc}");
        // 50 Hz asked (the setpoint rate): about 1500 samples over 30 s instead of 300.
        assert!(
            counters.samples > samples_above,
            "{answer:?}: {counters:?} {streams:?}"
        );
        println!(
            "{answer:?}: {} samples, formation RMS {:.4} m",
            counters.samples, out.summary.formation_rms
        );
    }
}

#[test]
fn predictors_that_need_the_leaders_input_are_refused() {
    // In the file: the field, the file and what is allowed.
    for p in ["robust", "standard"] {
        let text = external_toml("").replacen(
            "predictor = \"kinematic\"",
            &format!("predictor = \"{p}\""),
            1,
        );
        let e = Scenario::from_toml_str(&text, Path::new("ext.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("ext.toml")
                && e.contains("`predictor`")
                && e.contains(p)
                && e.contains("kinematic, robust-kinematic or none"),
            "{e}"
        );
    }
    // Without a predictor the default is kinematic, not robust.
    let text = external_toml("").replacen("predictor = \"kinematic\"\n", "", 1);
    let s = Scenario::from_toml_str(&text, Path::new("ext.toml")).unwrap();
    assert_eq!(s.predictor, PredictorKind::Kinematic);
    // On the command line (`--predictor robust` over a kinematic file).
    for p in [PredictorKind::Robust, PredictorKind::Standard] {
        let cfg = config("refused", external(1.0), p);
        let e = NetWorld::new(&cfg).unwrap_err().to_string();
        assert!(e.contains(p.name()) && e.contains("Omega"), "{e}");
    }
    for p in [PredictorKind::RobustKinematic, PredictorKind::None] {
        let cfg = config(&format!("ok-{p}"), external(1.0), p);
        NetWorld::new(&cfg).unwrap();
    }
    // A reference with an external leader, a position source without one, no reference for
    // ours: each refused, naming the field.
    let both = PAPER.replacen(REFERENCE, &format!("{REFERENCE}\nexternal = true"), 1);
    let cases = [
        (both, "leader.reference"),
        (
            PAPER.replacen(REFERENCE, &format!("{REFERENCE}\nposition = \"local\""), 1),
            "leader.position",
        ),
        (PAPER.replacen(REFERENCE, "", 1), "leader.reference"),
    ];
    for (text, field) in cases {
        let e = Scenario::from_toml_str(&text, Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains(&format!("`{field}`")), "{e}");
    }
    // `position = "local"` is taken.
    let s = Scenario::from_toml_str(&external_toml("position = \"local\""), Path::new("l.toml"))
        .unwrap();
    assert_eq!(
        s.external.unwrap().position,
        station::schema::PositionSource::Local
    );
    // No virtual simulation of a leader that is not there.
    let e = external(1.0).check_simulated().unwrap_err().to_string();
    assert!(
        e.contains("external leader") && e.contains("--network"),
        "{e}"
    );
}
