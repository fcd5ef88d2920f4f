//! The fault matrix: the paper scenario (cut to 26 s) over real processes with the link
//! emulator impairing the followers' downlink (the prediction path) in each of the ways a real
//! link does, from 5 s to 19 s of the emulator's clock (about 4 s to 18 s of the scenario,
//! across the formation switch). For every case: nothing crashes, the formation stays bounded
//! while the fault lasts and recovers after it ends, and the counters of the emulator and of
//! the vehicles account for each other. A clean baseline runs beside the faulty cases; all run
//! at once, each with its own processes and ephemeral ports.

mod common;

use common::*;
use std::path::PathBuf;
use std::time::Duration;

/// Scenario length [s]: the switch at 15 s, an outage at about 18-20 s, time to recover.
const DURATION: f64 = 26.0;

/// When the random faults hit, in seconds of the emulator's clock.
const FAULT_WINDOW: &str = "5-19";

struct Case {
    name: &'static str,
    /// link-emu fault flags for both followers' links.
    faults: &'static [&'static str],
    /// Extra flags for follower 3's link only.
    follower3_only: &'static [&'static str],
    /// Bound on the formation error once formed, outside the switch transient
    /// (4 <= t < 15, t >= 17.5) [m].
    bound: f64,
}

const CASES: &[Case] = &[
    Case {
        name: "no fault (baseline)",
        faults: &[],
        follower3_only: &[],
        bound: 0.06,
    },
    Case {
        name: "loss 10%",
        faults: &["--loss-down", "10"],
        follower3_only: &[],
        bound: 0.06,
    },
    Case {
        name: "loss 30%",
        faults: &["--loss-down", "30"],
        follower3_only: &[],
        bound: 0.06,
    },
    Case {
        name: "bursty loss (GE p=5% r=30%)",
        faults: &["--ge-down", "5,30"],
        follower3_only: &[],
        bound: 0.06,
    },
    Case {
        name: "jitter 50 ms, order kept",
        faults: &["--jitter-down", "0.05"],
        follower3_only: &[],
        bound: 0.06,
    },
    Case {
        name: "duplicates 20%",
        faults: &["--duplicate-down", "20"],
        follower3_only: &[],
        bound: 0.06,
    },
    Case {
        name: "reordering 10%",
        faults: &["--reorder-down", "10"],
        follower3_only: &[],
        bound: 0.15,
    },
    Case {
        name: "corruption 5%",
        faults: &["--corrupt-down", "5"],
        follower3_only: &[],
        bound: 0.06,
    },
    Case {
        name: "2 s outage of follower 3",
        faults: &[],
        follower3_only: &["--outage-down", "19-21"],
        bound: 0.3,
    },
];

struct Outcome {
    name: &'static str,
    worst: [f64; 2],
    end: [f64; 2],
    rms_after: f64,
    link: [serde_json::Value; 2],
    vehicle: [serde_json::Value; 2],
    events: String,
    rows: Vec<(f64, Vec<f64>)>,
    gcs_drops: u64,
    dir: PathBuf,
    begin: f64,
    velocities: Vec<(f64, f64)>,
}

fn run_case(i: usize, case: &Case) -> Outcome {
    let dir = scratch(&format!("fault{i}"));
    let config = paper_with_duration(&dir, DURATION);
    let (mut gcs, port) = gcs_run(&dir, &config, 10.0, &[]);
    let gcs_addr = format!("udpout:127.0.0.1:{port}");
    let seed = (i + 1).to_string();
    let mut leader = vehicle(1, &gcs_addr, &dir, &[]);
    let mut links = Vec::new();
    let mut followers = Vec::new();
    for id in [2u8, 3] {
        let mut args = vec!["--delay-down", "0.4", "--seed", &seed];
        if !case.faults.is_empty() {
            args.extend(case.faults);
            args.extend(["--faults-during-down", FAULT_WINDOW]);
        }
        if id == 3 {
            args.extend(case.follower3_only);
        }
        let (emu, b) = link_emu(
            &gcs_addr,
            "udpin:127.0.0.1:0",
            &dir,
            &format!("link-{id}"),
            &args,
        );
        links.push(emu);
        followers.push(vehicle(
            id,
            &format!("udpout:127.0.0.1:{}", port_of(&b)),
            &dir,
            &[],
        ));
    }
    let status = gcs
        .wait(Duration::from_secs(90))
        .expect("gcs run did not finish");
    assert!(
        status.success(),
        "{}: gcs failed: {}",
        case.name,
        std::fs::read_to_string(dir.join("gcs.log")).unwrap()
    );
    // Every process is still alive at the end; their counters come with their exit.
    let link = [links[0].stop_for_stats(), links[1].stop_for_stats()];
    let vehicle = [followers[0].stop_for_stats(), followers[1].stop_for_stats()];
    leader.stop_for_stats();

    let rows = formation_rows(&dir.join("out/formation.csv"));
    // Once the formation has formed (4 s) and outside the switch's own transient.
    let outside_switch = |t: f64| t >= 4.0 && !(15.0..17.5).contains(&t);
    let mut worst = [0.0_f64; 2];
    let mut end = [0.0_f64; 2];
    for (t, e) in &rows {
        for f in 0..2 {
            if outside_switch(*t) {
                worst[f] = worst[f].max(e[f]);
            }
            if *t >= DURATION - 3.0 {
                end[f] = end[f].max(e[f]);
            }
        }
    }
    let summary = read_json(&dir.join("out/summary.json"));
    let rms_after = summary["predictors"]["robust"]["formation_rms_after_switch"]
        .as_f64()
        .unwrap();
    let vehicles = read_json(&dir.join("out/vehicles.json"));
    let gcs_drops = ["1", "2", "3"]
        .iter()
        .map(|id| {
            vehicles["vehicles"][id]["drops"]
                .as_object()
                .unwrap()
                .values()
                .map(|v| v.as_u64().unwrap())
                .sum::<u64>()
        })
        .sum::<u64>()
        + vehicles["bad_crc"].as_u64().unwrap();
    let events = std::fs::read_to_string(dir.join("out/events.log")).unwrap();
    let begin: f64 = events
        .lines()
        .find(|l| l.contains(" begin "))
        .and_then(|l| l.split_whitespace().next())
        .and_then(|t| t.parse().ok())
        .expect("begin event");
    let velocities = velocity_of_follower(&dir.join("out/formation.csv"), 2);
    Outcome {
        name: case.name,
        worst,
        end,
        rms_after,
        link,
        vehicle,
        events,
        rows,
        gcs_drops,
        dir,
        begin,
        velocities,
    }
}

/// (t, speed) of follower `index` (1-based, as in the CSV header) from the formation CSV.
fn velocity_of_follower(path: &std::path::Path, index: usize) -> Vec<(f64, f64)> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (vx, vy) = (col(&format!("f{index}_vx")), col(&format!("f{index}_vy")));
    lines
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|v| v.parse().unwrap()).collect();
            (f[0], f[vx].hypot(f[vy]))
        })
        .collect()
}

fn n(v: &serde_json::Value, key: &str) -> u64 {
    v[key]
        .as_u64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

#[test]
fn fault_matrix() {
    let handles: Vec<_> = CASES
        .iter()
        .enumerate()
        .map(|(i, c)| std::thread::spawn(move || run_case(i, c)))
        .collect();
    let outcomes: Vec<Outcome> = handles
        .into_iter()
        .map(|h| h.join().expect("case panicked"))
        .collect();

    eprintln!("| case | worst formation error f1 / f2 [m] | last 3 s f1 / f2 [m] | rms after switch [m] | emulator down (f1 link): released / dropped / duplicated / reordered / corrupted | vehicle valid frames f1 / f2 | vehicle stale f1 / f2 |");
    for o in &outcomes {
        let d = |k: usize| &o.link[k]["down"];
        eprintln!(
            "| {} | {:.3} / {:.3} | {:.3} / {:.3} | {:.4} | {} / {} / {} / {} / {} | {} / {} | {} / {} |",
            o.name,
            o.worst[0],
            o.worst[1],
            o.end[0],
            o.end[1],
            o.rms_after,
            n(d(0), "released"),
            n(d(0), "dropped_random") + n(d(0), "dropped_burst") + n(d(0), "dropped_outage"),
            n(d(0), "duplicated"),
            n(d(0), "reordered"),
            n(d(0), "corrupted"),
            n(&o.vehicle[0], "frames_ok"),
            n(&o.vehicle[1], "frames_ok"),
            o.vehicle[0]["drops"]["stale"],
            o.vehicle[1]["drops"]["stale"],
        );
    }

    for (case, o) in CASES.iter().zip(&outcomes) {
        assert!(
            o.rows.len() > 1000,
            "{}: only {} rows",
            o.name,
            o.rows.len()
        );
        for f in 0..2 {
            assert!(
                o.worst[f] < case.bound,
                "{}: follower {} error {} >= {}",
                o.name,
                f + 1,
                o.worst[f],
                case.bound
            );
            assert!(
                o.end[f] < 0.06,
                "{}: follower {} did not recover: {} m at the end",
                o.name,
                f + 1,
                o.end[f]
            );
            // The emulator's books balance, and the vehicle saw exactly what it released,
            // less what it corrupted (a corrupted frame never passes the receiver's checks).
            let d = &o.link[f]["down"];
            assert_eq!(
                n(d, "received") + n(d, "duplicated"),
                n(d, "released")
                    + n(d, "dropped_random")
                    + n(d, "dropped_burst")
                    + n(d, "dropped_outage")
                    + n(d, "pending"),
                "{}: emulator books do not balance: {d}",
                o.name
            );
            let delivered = n(d, "released") - n(d, "undelivered");
            let valid = n(&o.vehicle[f], "frames_ok");
            let missing = delivered.abs_diff(valid + n(d, "corrupted"));
            assert!(
                missing <= n(d, "undelivered"),
                "{}: follower {}: delivered {delivered}, valid {valid}, corrupted {}",
                o.name,
                f + 1,
                n(d, "corrupted")
            );
        }
        // The uplink is clean: the ground station dropped nothing.
        assert_eq!(o.gcs_drops, 0, "{}: ground station dropped frames", o.name);
    }

    // Each fault happened, as configured.
    let down = |i: usize, key: &str| n(&outcomes[i].link[0]["down"], key);
    let faults = |i: usize| {
        let d = &outcomes[i].link[0]["down"];
        [
            "dropped_random",
            "dropped_burst",
            "dropped_outage",
            "duplicated",
            "reordered",
            "corrupted",
            "jittered",
        ]
        .iter()
        .map(|k| n(d, k))
        .sum::<u64>()
    };
    assert_eq!(faults(0), 0, "the baseline must be clean");
    assert!(down(1, "dropped_random") > 0 && down(2, "dropped_random") > down(1, "dropped_random"));
    assert!(down(3, "dropped_burst") > 0);
    assert!(down(4, "jittered") > 0);
    assert!(down(5, "duplicated") > 0);
    assert!(down(6, "reordered") > 0);
    assert!(
        outcomes[6].vehicle[0]["drops"]["stale"].as_u64().unwrap() > 0,
        "overtaken setpoints must be counted stale"
    );
    assert!(down(7, "corrupted") > 0);
    assert!(n(&outcomes[8].link[1]["down"], "dropped_outage") > 50);

    // The outage: follower 3 coasts, holds still after 1 s without setpoints, then rejoins.
    let o = &outcomes[8];
    let at = |what: &str| -> Vec<f64> {
        o.events
            .lines()
            .filter(|l| l.ends_with(what))
            .filter_map(|l| l.split_whitespace().next()?.parse::<f64>().ok())
            .map(|now| now - o.begin - 0.4)
            .collect()
    };
    let coast = at("mode sysid=3 coasting");
    let hold = at("mode sysid=3 holding");
    let back = at("mode sysid=3 tracking");
    assert!(!coast.is_empty(), "no coasting: {}", o.events);
    let c = coast[0];
    let h = hold
        .iter()
        .copied()
        .find(|t| *t > c)
        .expect("no holding after coasting");
    assert!(
        (0.8..1.1).contains(&(h - c)),
        "holding {h} should follow coasting {c} by 0.9 s"
    );
    let resumed = back
        .iter()
        .copied()
        .find(|t| *t > h)
        .expect("follower 3 never resumed tracking");
    assert!(
        (1.0..3.0).contains(&(resumed - h)),
        "outage hold lasted {} s",
        resumed - h
    );
    let still = o
        .velocities
        .iter()
        .filter(|(t, _)| *t > h + 0.5 && *t < resumed - 0.1)
        .map(|(_, v)| *v)
        .fold(0.0, f64::max);
    assert!(still < 0.03, "follower 3 not holding still: {still} m/s");

    for o in outcomes {
        let _ = std::fs::remove_dir_all(o.dir);
    }
}
