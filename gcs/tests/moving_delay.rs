//! A link delay that moves (a step 0.4 -> 0.8 s at 10 s of the link's clock), in the network
//! world on virtual time: with the horizon measured (`link.delay = "measured"`) the formation
//! after the switch stays close to the constant-0.4 s run, while a horizon fixed at 0.4 s
//! falls behind. And bad delay profiles are refused with the file and line or the field.

use gcs::driver::DriverConfig;
use gcs::netsim::{NetWorld, NetWorldConfig};
use station::{PredictorKind, Scenario};
use std::path::{Path, PathBuf};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("formation-delay-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn scenario(file: &str) -> Scenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../configs")
        .join(file);
    Scenario::load(&path).unwrap()
}

/// The formation error after the switch of a network-world run of `file`.
fn after_switch(file: &str, predictor: PredictorKind) -> f64 {
    let name = format!("{file}-{}", predictor.name());
    let driver = DriverConfig::simulated(scenario(file), predictor);
    let cfg = NetWorldConfig::for_scenario(driver, scratch(&name)).unwrap();
    let outcome = NetWorld::simulate(&cfg).unwrap();
    if file.contains("measured") {
        // Each follower's horizon ends on the link's 0.8 s, from 30 samples (one a second).
        let text = std::fs::read_to_string(cfg.out.join("vehicles.json")).unwrap();
        let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
        for id in ["2", "3"] {
            let m = &doc["measured_delay"][id];
            assert_eq!(m["horizon"].as_f64(), Some(0.8), "{m}");
            assert!(m["samples"].as_u64().unwrap() >= 25, "{m}");
            assert_eq!(m["refused"].as_u64(), Some(0), "{m}");
        }
    }
    let _ = std::fs::remove_dir_all(&cfg.out);
    outcome.net.summary.formation_rms_after_switch
}

#[test]
fn a_measured_horizon_follows_a_delay_step_and_a_fixed_one_does_not() {
    // robust-kinematic predicts well over 0.8 s too; the paper's robust predictor is itself
    // worse over 0.8 s than over 0.4 s (docs/control.md), whatever the horizon's source.
    let p = PredictorKind::RobustKinematic;
    let constant = after_switch("paper.toml", p);
    let measured = after_switch("delay-step-measured.toml", p);
    let fixed = after_switch("delay-step-fixed.toml", p);
    // Measured (cargo run --release -p gcs -- simulate --network configs/...): 0.013803,
    // 0.016978 and 0.073389 m.
    assert!(
        measured < 1.5 * constant,
        "measured {measured} vs constant {constant}"
    );
    assert!(
        fixed > 3.0 * constant,
        "fixed {fixed} vs constant {constant}"
    );
}

#[test]
fn bad_delay_profiles_are_refused_with_the_file_and_line() {
    let dir = scratch("bad-profiles");
    std::fs::create_dir_all(&dir).unwrap();
    let profile = dir.join("delay.txt");
    std::fs::write(&profile, "# t delay\n0 0.4\n10 0.8\n5 0.6\n").unwrap();
    let base = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/delay-step-measured.toml"),
    )
    .unwrap();
    let cases = [
        ("step:0=0.4,10=-0.8".to_string(), "[0, 60]".to_string()),
        ("ramp:0=0.4,10=inf".to_string(), "finite".to_string()),
        (
            "step:10=0.4,5=0.8".to_string(),
            "strictly increasing".to_string(),
        ),
        (
            format!("file:{}", profile.display()),
            format!("{}:4: times must be strictly increasing", profile.display()),
        ),
    ];
    for (p, want) in cases {
        let text = base.replace("step:0=0.4,10=0.8", &p);
        let path = dir.join("s.toml");
        let e = Scenario::from_toml_str(&text, &path)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("s.toml") && e.contains("link.delay-profile-down") && e.contains(&want),
            "{p}: {e}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
