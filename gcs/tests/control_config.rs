//! Scenario files choose each robot's controller and a measured delay.

use gcs::Scenario;
use std::path::Path;
use vehicle_sim::ControllerKind;

fn paper_text() -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/paper.toml"))
        .unwrap()
}

fn parse(text: &str) -> Result<Scenario, String> {
    Scenario::from_toml_str(text, Path::new("s.toml")).map_err(|e| e.to_string())
}

fn kinds(s: &Scenario) -> Vec<ControllerKind> {
    s.robots().map(|r| r.vehicle.controller).collect()
}

#[test]
fn the_controller_is_chosen_scenario_wide_and_per_robot() {
    use ControllerKind::{ImplicitSta, Sta};
    assert_eq!(kinds(&Scenario::paper()), [Sta, Sta, Sta]);
    let all = paper_text().replace(
        "k2 = [100.0, 100.0]",
        "k2 = [100.0, 100.0]\nkind = \"implicit-sta\"",
    );
    assert_eq!(kinds(&parse(&all).unwrap()), [ImplicitSta; 3]);
    let one = all.replacen(
        "system_id = 3\n",
        "system_id = 3\ncontroller = \"sta\"\n",
        1,
    );
    assert_eq!(
        kinds(&parse(&one).unwrap()),
        [ImplicitSta, ImplicitSta, Sta]
    );
    let bad = paper_text().replacen(
        "system_id = 2\n",
        "system_id = 2\ncontroller = \"twisting\"\n",
        1,
    );
    let e = parse(&bad).unwrap_err();
    assert!(
        e.contains("s.toml") && e.contains("twisting") && e.contains("implicit-sta"),
        "{e}"
    );
}

#[test]
fn a_measured_delay_is_a_word_and_nothing_else() {
    let paper = Scenario::paper();
    assert!(!paper.measured_delay);
    assert_eq!(paper.delay, 0.4);
    let text = paper_text().replace("delay = 0.4 ", "delay = \"measured\" ");
    let s = parse(&text).unwrap();
    assert!(s.measured_delay);
    assert_eq!(s.delay, 0.0);
    let e = parse(&paper_text().replace("delay = 0.4 ", "delay = \"soon\" ")).unwrap_err();
    assert!(e.contains("s.toml") && e.contains("measured"), "{e}");
}
