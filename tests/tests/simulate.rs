//! `gcs simulate` as a user runs it: the real binary, real files.

mod common;

use common::{bin, pymavlink_tlog, read_json, root, run_with_timeout, scratch};
use std::process::Command;
use std::time::Duration;

const LIMIT: Duration = Duration::from_secs(120);

fn simulate(args: &[&str]) -> std::process::Output {
    let mut cmd = Command::new(bin("gcs"));
    cmd.arg("simulate").args(args);
    run_with_timeout(cmd, LIMIT)
}

/// `gcs simulate` on `paper` with its first `from` made `to` (written to `dir/bad{i}.toml`),
/// `flags` and `--out dir/<out>`. The error must name the file and `needle`.
fn simulate_edited(
    dir: &std::path::Path,
    paper: &str,
    i: usize,
    (from, to, needle): (&str, &str, &str),
    flags: &[&str],
    out: &str,
) -> std::process::Output {
    let path = dir.join(format!("bad{i}.toml"));
    std::fs::write(&path, paper.replacen(from, to, 1)).unwrap();
    let out_dir = dir.join(out);
    let mut args = vec![path.to_str().unwrap()];
    args.extend(flags);
    args.extend(["--out", out_dir.to_str().unwrap()]);
    let out = simulate(&args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(path.to_str().unwrap()) && err.contains(needle),
        "{to}: {err}"
    );
    out
}

#[test]
fn json_summary_has_every_predictor_and_metric() {
    let out_dir = scratch("json");
    let config = root().join("configs/paper.toml");
    let out = simulate(&[
        config.to_str().unwrap(),
        "--json",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let doc: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("stdout is one JSON object");
    assert_eq!(doc["scenario"], "paper");
    let preds = doc["predictors"].as_object().unwrap();
    let names: Vec<_> = preds.keys().cloned().collect();
    assert_eq!(
        names,
        [
            "kinematic",
            "none",
            "robust",
            "robust-kinematic",
            "standard"
        ]
    );
    for (name, m) in preds {
        for key in [
            "prediction_rms",
            "prediction_max",
            "formation_rms",
            "formation_max",
            "formation_rms_before_switch",
            "formation_rms_after_switch",
        ] {
            let v = m[key]
                .as_f64()
                .unwrap_or_else(|| panic!("{name}.{key} missing"));
            assert!(v.is_finite() && v >= 0.0, "{name}.{key} = {v}");
        }
    }
    // The paper's Fig. 5: robust beats standard in prediction and in formation after the switch.
    let m = |p: &str, k: &str| preds[p][k].as_f64().unwrap();
    assert!(m("robust", "prediction_rms") < m("standard", "prediction_rms"));
    assert!(
        m("robust", "formation_rms_after_switch") < m("standard", "formation_rms_after_switch")
    );
    for f in [
        "summary.json",
        "trace_robust.csv",
        "prediction_error.png",
        "formation_error.png",
        "trajectories_robust.png",
        "trajectories_standard.png",
    ] {
        let bytes = std::fs::read(out_dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(bytes.len() > 100, "{f} is too small");
        if f.ends_with(".png") {
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{f} is not a PNG");
        }
    }
    let csv = std::fs::read_to_string(out_dir.join("trace_robust.csv")).unwrap();
    assert_eq!(csv.lines().count(), 30_001, "header plus one row per step");
    let _ = std::fs::remove_dir_all(out_dir);
}

#[test]
fn two_runs_give_identical_csv_bytes() {
    let (a, b) = (scratch("det-a"), scratch("det-b"));
    for dir in [&a, &b] {
        let out = simulate(&["--predictor", "robust", "--out", dir.to_str().unwrap()]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let read = |d: &std::path::Path| std::fs::read(d.join("trace_robust.csv")).unwrap();
    assert!(read(&a) == read(&b), "traces differ between identical runs");
    assert!(
        !a.join("trace_standard.csv").exists(),
        "--predictor must run only that predictor"
    );
    let _ = (std::fs::remove_dir_all(a), std::fs::remove_dir_all(b));
}

#[test]
fn network_world_is_deterministic_and_its_tlog_opens_in_pymavlink() {
    let (a, b) = (scratch("net-a"), scratch("net-b"));
    // Faults from the scenario file, in the link emulator's vocabulary.
    let paper = std::fs::read_to_string(root().join("configs/paper.toml")).unwrap();
    let config = a.join("lossy.toml");
    std::fs::write(
        &config,
        paper.replace(
            "[link]\n",
            "[link]\nloss-down = 20\njitter-down = 0.01\nseed = 4\n",
        ),
    )
    .unwrap();
    for dir in [&a, &b] {
        let out = simulate(&[
            config.to_str().unwrap(),
            "--network",
            "--predictor",
            "robust",
            "--out",
            dir.join("out").to_str().unwrap(),
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    for file in [
        "summary.json",
        "telemetry.tlog",
        "formation.csv",
        "vehicles.json",
    ] {
        let read = |d: &std::path::Path| std::fs::read(d.join("out").join(file)).unwrap();
        assert!(
            read(&a) == read(&b),
            "{file} differs between identical runs"
        );
    }
    let out = a.join("out");
    for file in [
        "events.log",
        "formation_error.png",
        "prediction_error.png",
        "trajectories_robust.png",
    ] {
        assert!(out.join(file).exists(), "{file} missing");
    }
    let vehicles = read_json(&out.join("vehicles.json"));
    let down = &vehicles["links"]["2"]["down"];
    assert!(down["dropped_random"].as_u64().unwrap() > 100, "{down}");
    assert!(down["jittered"].as_u64().unwrap() > 100, "{down}");
    // The tlog is a standard one: pymavlink reads every frame, in time order, on the
    // virtual clock (30.4 s from the fixed epoch 2026-01-01, then the exit's HOLD, answered
    // within its bound of 1.8 s).
    let report = pymavlink_tlog(&out.join("telemetry.tlog"));
    assert_eq!(report["bad"], 0, "{report}");
    assert_eq!(report["monotonic"], true, "{report}");
    assert!(report["messages"].as_u64().unwrap() > 15_000, "{report}");
    let first = report["first"].as_f64().unwrap();
    let last = report["last"].as_f64().unwrap();
    assert!((first - 1_767_225_600.0).abs() < 1e-3, "{report}");
    assert!((30.0..32.5).contains(&(last - first)), "{report}");
    let _ = (std::fs::remove_dir_all(a), std::fs::remove_dir_all(b));
}

#[test]
fn table_lists_every_predictor() {
    let dir = scratch("table");
    let out = simulate(&["--out", dir.to_str().unwrap()]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for name in [
        "none",
        "kinematic",
        "standard",
        "robust",
        "robust-kinematic",
    ] {
        for controller in ["sta", "implicit-sta", "stock-rover", "px4-rover"] {
            assert!(
                text.lines().any(|l| {
                    let mut w = l.split_whitespace();
                    w.next() == Some(controller) && w.next() == Some(name)
                }),
                "no row for {controller} {name}:\n{text}"
            );
        }
    }
    // `sta` is the paper's explicit Euler: its numbers are today's.
    let robust = text
        .lines()
        .find(|l| l.starts_with("sta ") && l.split_whitespace().nth(1) == Some("robust"))
        .unwrap();
    let v: Vec<&str> = robust.split_whitespace().collect();
    assert_eq!((v[2], v[7]), ("0.021871", "0.018922"), "{robust}");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn invalid_config_is_refused_naming_file_and_field() {
    let dir = scratch("badcfg");
    let paper = std::fs::read_to_string(root().join("configs/paper.toml")).unwrap();
    let cases = [
        ("step = 0.001", "step = -0.001", "time.step"),
        ("delay = 0.4", "delay = 0.4003", "link.delay"),
        (
            "k2 = [100.0, 100.0]",
            "k2 = [100.0, 0.0]",
            "controller.k2[1]",
        ),
        ("hand = 0.045", "hand = nan", "plant.hand"),
        ("[link]", "[link]\nlatency = 3", "latency"),
    ];
    for (i, (from, to, field)) in cases.iter().enumerate() {
        let out = simulate_edited(&dir, &paper, i, (from, to, field), &[], "o");
        assert!(!out.status.success(), "{to} was accepted");
    }
    let out = simulate(&["--predictor", "smith"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("robust-kinematic"));
    let _ = std::fs::remove_dir_all(dir);
}

/// Every bad value the hardening issue found (huge, tiny, odd) is refused before anything
/// runs: a message naming the file and the field, and exit code 1, never a panic (101) or an
/// abort (134).
#[test]
fn huge_and_odd_config_values_are_refused_by_name() {
    let dir = scratch("bad-configs");
    let paper = std::fs::read_to_string(root().join("configs/paper.toml")).unwrap();
    let cases = [
        ("delay = 0.4", "delay = 1e300", "link.delay"),
        ("delay = 0.4", "delay = 1e6", "link.delay"),
        ("duration = 30.0", "duration = 1e12", "time.duration"),
        ("step = 0.001", "step = 1e-12", "time.step"),
        (
            "offset = [0.0, 0.6]",
            "offset = [1e308, 0.6]",
            "followers[0].formation[1].offset[0]",
        ),
        (
            "k1 = [100.0, 100.0]",
            "k1 = [1e308, 100.0]",
            "controller.k1[0]",
        ),
        ("system_id = 2", "system_id = 255", "followers[0].system_id"),
        (
            "index = 1 }",
            "index = 99 }",
            "followers[0].disturbance.index",
        ),
        (
            "offset = [0.0, 0.6]",
            "offset = [0.0, 0.6, 1.0]",
            "exactly 2 numbers",
        ),
    ];
    for (i, (from, to, needle)) in cases.iter().enumerate() {
        assert!(paper.contains(from), "fixture: {from}");
        let out = simulate_edited(
            &dir,
            &paper,
            i,
            (from, to, needle),
            &["--predictor", "none"],
            "out",
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{to}: {err}");
    }
}
