//! The operator's controls on virtual time, in the network world: holding every vehicle stops
//! the fleet within 0.5 s plus each vehicle's link delay, the scenario's clock pauses, and
//! resuming forms the formation again within 1.5 times the settling time of its start. One
//! vehicle held alone stops while the formation goes on. Each action is an event.

mod common;

use common::{formation_rows, net_config, scratch};
use gcs::controls::{Command, OperatorAction};
use gcs::netsim::NetWorld;
use station::{PredictorKind, Scenario};
use std::time::Duration;

/// Below this every follower counts as formed [m]: well above the paper scenario's steady
/// error (a few mm), well below its start (0.5-0.7 m off its slot).
const FORMED: f64 = 0.05;

/// Below this a vehicle counts as stopped [m/s] (the paper's vehicles move at about 0.2 m/s).
const STOPPED: f64 = 0.02;

fn speed(world: &NetWorld, id: u8) -> f64 {
    let z = world.vehicle(id).expect("running").vehicle().zeta();
    z[2].hypot(z[3])
}

/// Runs `world` from now to station time `until` in 10 ms steps, recording every vehicle's
/// speed: `(station time, [speed of 1, 2, 3])`.
fn run_recording(world: &mut NetWorld, until: f64) -> Vec<(f64, [f64; 3])> {
    let mut out = Vec::new();
    let mut t = world.now().as_secs_f64();
    while t < until {
        t += 0.01;
        world.run_until(Duration::from_secs_f64(t)).unwrap();
        out.push((t, [speed(world, 1), speed(world, 2), speed(world, 3)]));
    }
    out
}

/// The first time from which the speed of vehicle `i` stays below [`STOPPED`] to the end of
/// `speeds`.
fn stopped_from(speeds: &[(f64, [f64; 3])], i: usize) -> f64 {
    let last_moving = speeds.iter().rposition(|(_, s)| s[i] >= STOPPED);
    match last_moving {
        Some(k) if k + 1 < speeds.len() => speeds[k + 1].0,
        Some(_) => f64::INFINITY,
        None => speeds[0].0,
    }
}

/// The first scenario time in `[from, to)` from which every follower stays formed until `to`.
fn formed_from(rows: &[(f64, Vec<f64>)], from: f64, to: f64) -> f64 {
    let window: Vec<_> = rows.iter().filter(|(t, _)| *t >= from && *t < to).collect();
    let last_off = window
        .iter()
        .rposition(|(_, e)| e.iter().any(|e| *e >= FORMED));
    match last_off {
        None => from,
        Some(k) if k + 1 < window.len() => window[k + 1].0,
        Some(_) => f64::INFINITY,
    }
}

#[test]
fn hold_all_stops_the_fleet_and_resume_forms_it_again_within_its_settling_time() {
    let dir = scratch("operator", "hold-all");
    // The paper's scenario, before its formation switch (15 s): the followers start 0.5-0.7 m
    // off their slots and form up; 0.4 s links to the followers, none to the leader.
    let mut s = Scenario::paper();
    s.steps = (14.0 / s.dt).round() as usize;
    let delay = s.delay;
    let mut world =
        NetWorld::new(&net_config(dir.clone(), s, PredictorKind::Robust, vec![])).unwrap();
    // Station time 0 is scenario time -r.
    let (hold_at, resume_at) = (6.0 + delay, 9.0 + delay);
    world.run_until(Duration::from_secs_f64(hold_at)).unwrap();
    let moving = [speed(&world, 1), speed(&world, 2), speed(&world, 3)];
    assert!(
        moving.iter().all(|v| *v > 0.1),
        "moving before the hold: {moving:?}"
    );
    world
        .operate(Command::Act(OperatorAction::HoldAll))
        .unwrap();
    assert!(world.driver().station().paused());
    let held = run_recording(&mut world, resume_at);
    for (i, id) in [1u8, 2, 3].into_iter().enumerate() {
        let link = if id == 1 { 0.0 } else { delay };
        let took = stopped_from(&held, i) - hold_at;
        eprintln!("sysid {id}: stopped {took:.3} s after hold all (link {link} s)");
        assert!(
            took <= 0.5 + link,
            "sysid {id} took {took:.3} s to stop (bound 0.5 + {link} s)"
        );
    }
    world
        .operate(Command::Act(OperatorAction::ResumeAll))
        .unwrap();
    assert!(!world.driver().station().paused());
    world.run().unwrap();
    let out = world.finish().unwrap();
    assert!(!out.net.interrupted);
    let rows = formation_rows(&dir);
    // The scenario's clock stood still while held: scenario time 6 s at both ends.
    let paused_t = 6.0;
    let t_end = rows.last().unwrap().0;
    assert!(
        (t_end - 14.0).abs() < 0.05,
        "the run still runs its 14 s ({t_end})"
    );
    let start = formed_from(&rows, 0.0, paused_t);
    let again = formed_from(&rows, paused_t, t_end) - paused_t;
    eprintln!("formed {start:.2} s after the start, {again:.2} s after the resume");
    assert!(
        start.is_finite() && start > 0.1,
        "the start has a settling time ({start})"
    );
    assert!(
        again <= 1.5 * start,
        "formed again {again:.2} s after the resume, 1.5 x {start:.2} s allowed"
    );
    let log = common::events(&dir);
    for what in [
        "operator hold all",
        "operator resume",
        "held (operator)",
        "released (operator)",
    ] {
        assert!(log.contains(what), "no `{what}` in the events:\n{log}");
    }
}

#[test]
fn one_vehicle_held_alone_stops_while_the_formation_goes_on() {
    let dir = scratch("operator", "hold-one");
    let mut s = Scenario::paper();
    s.steps = (10.0 / s.dt).round() as usize;
    let delay = s.delay;
    let mut world =
        NetWorld::new(&net_config(dir.clone(), s, PredictorKind::Robust, vec![])).unwrap();
    let hold_at = 5.0 + delay;
    world.run_until(Duration::from_secs_f64(hold_at)).unwrap();
    world.operate(Command::Toggle(3)).unwrap();
    assert!(
        !world.driver().station().paused(),
        "one vehicle held: the clock runs"
    );
    let speeds = run_recording(&mut world, hold_at + 2.0);
    let took = stopped_from(&speeds, 2) - hold_at;
    assert!(took <= 0.5 + delay, "sysid 3 took {took:.3} s to stop");
    assert!(
        speeds.last().unwrap().1[..2].iter().all(|v| *v > 0.1),
        "the leader and sysid 2 go on: {:?}",
        speeds.last()
    );
    // Toggled again: released. An id the station does not command is refused in words.
    world.operate(Command::Toggle(3)).unwrap();
    world.operate(Command::Toggle(99)).unwrap();
    world.run().unwrap();
    world.finish().unwrap();
    let log = common::events(&dir);
    assert!(
        log.contains("operator hold sysid=3") && log.contains("operator release sysid=3"),
        "{log}"
    );
    assert!(
        log.contains("sysid=99 is not a vehicle this station commands"),
        "{log}"
    );
    let rows = formation_rows(&dir);
    assert!(
        rows.last().unwrap().1[1] < FORMED,
        "sysid 3 formed again by the end: {:?}",
        rows.last()
    );
}

#[test]
fn disarm_all_disarms_every_vehicle_and_resume_arms_them_again() {
    let dir = scratch("operator", "disarm");
    let mut s = Scenario::paper();
    s.steps = (10.0 / s.dt).round() as usize;
    let delay = s.delay;
    let mut world =
        NetWorld::new(&net_config(dir.clone(), s, PredictorKind::Robust, vec![])).unwrap();
    world
        .run_until(Duration::from_secs_f64(4.0 + delay))
        .unwrap();
    let armed = |w: &NetWorld| [1u8, 2, 3].map(|id| w.vehicle(id).unwrap().status().armed);
    assert_eq!(armed(&world), [true; 3]);
    world
        .operate(Command::Act(OperatorAction::DisarmAll))
        .unwrap();
    assert!(
        world.driver().station().paused(),
        "a disarm holds every vehicle too"
    );
    // Within a round trip of the slowest link (0.4 s each way) plus a retry's margin.
    world
        .run_until(Duration::from_secs_f64(4.0 + delay + 1.0))
        .unwrap();
    assert_eq!(armed(&world), [false; 3]);
    world
        .operate(Command::Act(OperatorAction::ResumeAll))
        .unwrap();
    world
        .run_until(Duration::from_secs_f64(4.0 + delay + 3.0))
        .unwrap();
    assert_eq!(armed(&world), [true; 3], "armed again by the resume");
    world.run().unwrap();
    world.finish().unwrap();
    let log = common::events(&dir);
    assert_eq!(log.matches("disarmed (ACCEPTED)").count(), 3, "{log}");
    let rows = formation_rows(&dir);
    let last = &rows.last().unwrap().1;
    assert!(
        last.iter().all(|e| *e < FORMED),
        "formed again by the end: {last:?}"
    );
}
