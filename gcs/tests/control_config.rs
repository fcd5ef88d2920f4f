//! Scenario files choose each robot's controller and a measured delay.

mod common;

use common::paper_text;
use station::Scenario;
use std::path::Path;
use vehicle_sim::ControllerKind;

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

#[test]
fn implicit_sta_cuts_every_followers_input_variation_tenfold_at_the_same_formation() {
    use gcs::simulate::ControllerChoice;
    use gcs::world::World;
    use station::PredictorKind;
    let paper = Scenario::paper();
    let run = |kind| {
        let mut w = World::new(
            &ControllerChoice::All(kind).apply(&paper),
            PredictorKind::Robust,
        );
        let summary = w.run(|_| {});
        (summary, w.inputs())
    };
    let (sta, sta_inputs) = run(ControllerKind::Sta);
    let (implicit, implicit_inputs) = run(ControllerKind::ImplicitSta);
    // `sta` is today's controller: today's numbers.
    assert_eq!(format!("{:.5}", sta.prediction_rms), "0.02187");
    assert_eq!(format!("{:.5}", sta.formation_rms_after_switch), "0.01892");
    // Measured: force 1390 -> 0.72 and 1085 -> 0.83 N/s, torque 90.6 -> 0.0078 and
    // 95.0 -> 0.0031 N m/s; formation after the switch 0.018922 -> 0.019223 m.
    for (e, i) in sta_inputs.iter().zip(&implicit_inputs) {
        assert!(e.force_tv_per_s > 10.0 * i.force_tv_per_s, "{e:?} {i:?}");
        assert!(e.torque_tv_per_s > 10.0 * i.torque_tv_per_s, "{e:?} {i:?}");
        assert!(e.force_step_rms > 10.0 * i.force_step_rms, "{e:?} {i:?}");
    }
    assert!(
        implicit.formation_rms_after_switch <= 1.1 * sta.formation_rms_after_switch,
        "{implicit:?} vs {sta:?}"
    );
}
