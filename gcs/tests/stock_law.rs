//! The stock Rover law (`stock-rover`) where the ground station's worlds use it: chosen in a
//! scenario, put on the followers only by `gcs simulate --controller stock-rover`, and run in
//! the simulation world and the network world.

mod common;

use gcs::simulate::ControllerChoice;
use gcs::world::World;
use station::{PredictorKind, Scenario};
use std::path::Path;
use vehicle_sim::ControllerKind;

fn kinds(s: &Scenario) -> Vec<ControllerKind> {
    s.robots().map(|r| r.vehicle.controller).collect()
}

#[test]
fn stock_rover_is_a_scenario_controller_and_a_followers_choice() {
    use ControllerKind::{Sta, StockRover};
    let text = common::paper_text();
    let one = text.replacen(
        "system_id = 3\n",
        "system_id = 3\ncontroller = \"stock-rover\"\n",
        1,
    );
    let s = Scenario::from_toml_str(&one, Path::new("s.toml")).unwrap();
    assert_eq!(kinds(&s), [Sta, Sta, StockRover]);
    // The comparison changes the followers' controller only.
    let all = ControllerChoice::All(StockRover).apply(&Scenario::paper());
    assert_eq!(kinds(&all), [Sta, StockRover, StockRover]);
    let bad = "stick".parse::<ControllerChoice>().unwrap_err();
    assert!(bad.contains("stock-rover"), "{bad}");
}

#[test]
fn followers_on_the_stock_law_follow_but_far_less_closely_than_on_sta() {
    let paper = Scenario::paper();
    let run = |kind| {
        World::new(
            &ControllerChoice::All(kind).apply(&paper),
            PredictorKind::Robust,
        )
        .run(|_| {})
    };
    let sta = run(ControllerKind::Sta);
    let stock = run(ControllerKind::StockRover);
    // The leader is the same robot on the same reference: the same prediction error.
    assert_eq!(sta.prediction_rms, stock.prediction_rms);
    assert!(stock.formation_rms_after_switch.is_finite());
    // The default follow gain (FOLL_POS_P 0.1) leaves the start's and the switch's offsets
    // decaying over 10 s: far behind sta, but closing (below the 0.6 m switch offset and the
    // start's 0.7 m).
    assert!(
        stock.formation_rms_after_switch > 5.0 * sta.formation_rms_after_switch,
        "stock {} sta {}",
        stock.formation_rms_after_switch,
        sta.formation_rms_after_switch
    );
    assert!(
        stock.formation_rms_after_switch < 0.5,
        "{}",
        stock.formation_rms_after_switch
    );
}

#[test]
fn the_stock_law_runs_in_the_network_world() {
    use gcs::driver::DriverConfig;
    use gcs::netsim::{NetWorld, NetWorldConfig};

    let scenario = ControllerChoice::All(ControllerKind::StockRover).apply(&Scenario::paper());
    let dir = std::env::temp_dir().join(format!("formation-stock-law-{}", std::process::id()));
    let driver = DriverConfig::simulated(scenario, PredictorKind::Robust);
    let cfg = NetWorldConfig::for_scenario(driver, dir.clone()).unwrap();
    let outcome = NetWorld::simulate(&cfg).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    let after = outcome.net.summary.formation_rms_after_switch;
    // The virtual world's 0.31 m, give or take what the message path changes.
    assert!(after > 0.1 && after < 0.5, "after the switch {after}");
}
