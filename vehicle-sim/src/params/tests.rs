//! Tests of the parameter protocol, through the node as a client sees it: frames in, frames
//! out.

use super::*;
use crate::node::{NodeConfig, VehicleNode};
use crate::paper_robot;
use proto::contract::{TargetSetpoint, VehicleMode};
use proto::dialect::{
    MavCmd, MavResult, COMMAND_LONG_DATA, PARAM_REQUEST_LIST_DATA, PARAM_REQUEST_READ_DATA,
    PARAM_SET_DATA,
};
use proto::frame::{encode_v2, RawFrame};

fn node() -> VehicleNode {
    VehicleNode::new(
        &paper_robot(1).unwrap(),
        &NodeConfig {
            system_id: 2,
            autostart: true,
            operators: vec![245],
            ..NodeConfig::default()
        },
        0,
    )
}

fn send(n: &mut VehicleNode, m: &MavMessage, compid: u8) -> Vec<MavMessage> {
    let t = n.time();
    let f = RawFrame::parse(&encode_v2(m, 245, compid, 0)).unwrap();
    n.on_frame(t, &f, 0)
        .replies
        .iter()
        .map(|b| RawFrame::parse(b).unwrap().decode().unwrap())
        .collect()
}

fn list() -> MavMessage {
    MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
        target_system: 2,
        target_component: 1,
    })
}

fn read(name: &str, index: i16) -> MavMessage {
    MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: index,
        target_system: 2,
        target_component: 1,
        param_id: name.into(),
    })
}

fn set(name: &str, value: f32, kind: MavParamType) -> MavMessage {
    MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: value,
        target_system: 2,
        target_component: 1,
        param_id: name.into(),
        param_type: kind,
    })
}

fn real(name: &str, value: f32) -> MavMessage {
    set(name, value, MavParamType::MAV_PARAM_TYPE_REAL32)
}

/// (name, index, count, value) of a PARAM_VALUE.
fn value_of(m: &MavMessage) -> Option<(String, u16, u16, f32)> {
    match m {
        MavMessage::PARAM_VALUE(d) => {
            assert_eq!(d.param_type, MavParamType::MAV_PARAM_TYPE_REAL32);
            Some((
                d.param_id.to_str().unwrap().to_string(),
                d.param_index,
                d.param_count,
                d.param_value,
            ))
        }
        _ => None,
    }
}

fn error_of(m: &MavMessage) -> Option<MavParamError> {
    match m {
        MavMessage::PARAM_ERROR(d) => {
            assert_eq!((d.target_system, d.target_component), (245, 190));
            Some(d.error)
        }
        _ => None,
    }
}

/// Steps `n` for `steps` steps, returning the frames of each step, decoded.
fn steps(n: &mut VehicleNode, steps: usize) -> Vec<Vec<MavMessage>> {
    (0..steps)
        .map(|_| {
            let mut out = Vec::new();
            n.step(0, &mut out);
            out.iter()
                .map(|b| RawFrame::parse(b).unwrap().decode().unwrap())
                .collect()
        })
        .collect()
}

fn values(per_step: &[Vec<MavMessage>]) -> Vec<(String, u16, u16, f32)> {
    per_step.iter().flatten().filter_map(value_of).collect()
}

const DEFAULTS: [f32; 11] = [
    100.0, 100.0, 100.0, 100.0, 1.0, 1.0, 0.16, 1.2e-4, 0.1, 1.0, 50.0,
];

#[test]
fn a_list_sends_every_value_once_in_index_order_one_per_step() {
    let mut n = node();
    assert!(send(&mut n, &list(), 190).is_empty(), "paced, not at once");
    let out = steps(&mut n, 30);
    let got = values(&out);
    let want: Vec<_> = PARAMS
        .iter()
        .zip(DEFAULTS)
        .enumerate()
        .map(|(i, (p, v))| (p.name.to_string(), i as u16, 11, v))
        .collect();
    assert_eq!(got, want);
    assert!(out
        .iter()
        .all(|s| s.iter().filter_map(value_of).count() <= 1));
    assert_eq!(n.params().lists, 1);
}

#[test]
fn read_by_name_and_by_index() {
    let mut n = node();
    let r = send(&mut n, &read("NOM_MASS", -1), 190);
    assert_eq!(
        r.iter().filter_map(value_of).collect::<Vec<_>>(),
        vec![("NOM_MASS".to_string(), 6, 11, 0.16)]
    );
    // By index, the name ignored.
    let r = send(&mut n, &read("whatever", 10), 190);
    assert_eq!(
        value_of(&r[0]),
        Some(("TELEM_RATE".to_string(), 10, 11, 50.0))
    );
    assert_eq!(n.params().reads, 2);
}

#[test]
fn unknown_names_and_indices_get_param_error_and_nothing_else() {
    let mut n = node();
    for m in [
        read("NO_SUCH", -1),
        read("", 11),
        read("STA_K1_1", 99),
        real("NO_SUCH", 1.0),
        real("sta_k1_1", 1.0),
    ] {
        let r = send(&mut n, &m, 190);
        assert_eq!(
            r.iter().map(error_of).collect::<Vec<_>>(),
            vec![Some(MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST)],
            "{m:?}"
        );
    }
    let c = n.params();
    assert_eq!((c.unknown, c.values_sent, c.sets, c.reads), (5, 0, 0, 0));
}

#[test]
fn a_set_takes_effect_on_the_running_controller_at_the_next_step() {
    // Two identical vehicles tracking the same setpoint; one is retuned mid-run.
    let sp = TargetSetpoint {
        time_of_validity_ms: 0,
        target_system: 2,
        position: [0.0, 2.0],
        velocity: [0.0, 0.0],
    };
    let (mut a, mut b) = (node(), node());
    for n in [&mut a, &mut b] {
        let f = RawFrame::parse(&encode_v2(&sp.encode(), 255, 190, 0)).unwrap();
        n.on_frame(0.0, &f, 0);
        steps(n, 200);
    }
    assert_eq!(a.vehicle().state(), b.vehicle().state(), "deterministic");
    let r = send(&mut b, &real("STA_K1_1", 400.0), 190);
    assert_eq!(
        r.iter().filter_map(value_of).collect::<Vec<_>>(),
        vec![("STA_K1_1".to_string(), 0, 11, 400.0)]
    );
    assert_eq!(r.len(), 1, "accepted: no PARAM_ERROR");
    assert_eq!(b.runtime().controller().sta.gains.k1[0], 400.0);
    let _ = steps(&mut a, 1);
    let _ = steps(&mut b, 1);
    assert_ne!(
        a.vehicle().last_control().omega.x,
        b.vehicle().last_control().omega.x,
        "the very next step uses the new gain"
    );
    assert_eq!(
        a.vehicle().last_control().omega.y,
        b.vehicle().last_control().omega.y,
        "the other axis keeps its own"
    );
    // Every controller parameter lands where it should.
    for (name, v) in [
        ("STA_K1_2", 11.0),
        ("STA_K2_1", 12.0),
        ("STA_K2_2", 13.0),
        ("STA_LAMBDA_1", 2.0),
        ("STA_LAMBDA_2", 3.0),
        ("NOM_MASS", 0.25),
        ("NOM_INERTIA", 2e-4),
    ] {
        assert_eq!(send(&mut b, &real(name, v), 190).len(), 1);
    }
    let c = b.runtime().controller();
    assert_eq!(
        (
            c.sta.gains.k1[1],
            c.sta.gains.k2,
            c.sliding.lambda.x,
            c.sliding.lambda.y,
            c.feedback.params.mass as f32,
            c.feedback.params.inertia as f32
        ),
        (11.0, [12.0, 13.0], 2.0, 3.0, 0.25, 2e-4)
    );
}

#[test]
fn failsafe_times_and_telemetry_rate_are_live() {
    let mut n = node();
    assert_eq!(send(&mut n, &real("FS_COAST", 0.05), 190).len(), 1);
    assert_eq!(send(&mut n, &real("FS_HOLD", 0.2), 190).len(), 1);
    let sp = TargetSetpoint {
        time_of_validity_ms: 0,
        target_system: 2,
        position: [-1.0, 1.0],
        velocity: [0.1, 0.0],
    };
    let f = RawFrame::parse(&encode_v2(&sp.encode(), 255, 190, 0)).unwrap();
    n.on_frame(0.0, &f, 0);
    steps(&mut n, 60);
    assert_eq!(n.mode(), VehicleMode::Coasting, "coasts after 0.05 s");
    steps(&mut n, 150);
    assert_eq!(n.mode(), VehicleMode::Holding, "holds after 0.2 s, not 1 s");
    // TELEM_RATE 25: the contract's messages every 40 ms.
    assert_eq!(
        value_of(&send(&mut n, &real("TELEM_RATE", 25.0), 190)[0]).map(|v| v.3),
        Some(25.0)
    );
    let out = steps(&mut n, 400);
    let positions = out
        .iter()
        .flatten()
        .filter(|m| matches!(m, MavMessage::LOCAL_POSITION_NED(_)))
        .count();
    assert_eq!(positions, 10);
}

#[test]
fn refused_sets_answer_the_unchanged_value_and_say_why() {
    let mut n = node();
    let cases = [
        (
            real("STA_K1_1", -1.0),
            100.0,
            MavParamError::MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
        ),
        (
            real("STA_K1_1", f32::NAN),
            100.0,
            MavParamError::MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
        ),
        (
            real("STA_K1_1", f32::INFINITY),
            100.0,
            MavParamError::MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
        ),
        (
            real("NOM_MASS", 1e7),
            0.16,
            MavParamError::MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
        ),
        // FS_COAST above FS_HOLD (1 s), FS_HOLD below FS_COAST (0.1 s).
        (
            real("FS_COAST", 5.0),
            0.1,
            MavParamError::MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
        ),
        (
            real("FS_HOLD", 0.05),
            1.0,
            MavParamError::MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
        ),
        (
            real("TELEM_RATE", 5000.0),
            50.0,
            MavParamError::MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
        ),
        (
            set("STA_K1_1", 150.0, MavParamType::MAV_PARAM_TYPE_INT32),
            100.0,
            MavParamError::MAV_PARAM_ERROR_TYPE_MISMATCH,
        ),
        (
            set("STA_K1_1", 150.0, MavParamType::MAV_PARAM_TYPE_REAL64),
            100.0,
            MavParamError::MAV_PARAM_ERROR_TYPE_MISMATCH,
        ),
    ];
    for (m, unchanged, why) in cases {
        let r = send(&mut n, &m, 190);
        assert_eq!(r.len(), 2, "{m:?}");
        assert_eq!(value_of(&r[0]).map(|v| v.3), Some(unchanged), "{m:?}");
        assert_eq!(error_of(&r[1]), Some(why), "{m:?}");
    }
    let c = n.params();
    assert_eq!((c.refused_range, c.refused_type, c.sets), (7, 2, 0));
    assert_eq!(n.runtime().config().coast_after, 0.1);
    assert_eq!(n.runtime().controller().sta.gains.k1[0], 100.0);
    // A param_type outside MAV_PARAM_TYPE does not decode: dropped and counted.
    let bytes =
        proto::frame::encode_v2_patched(&real("STA_K1_1", 1.0), 245, 190, 0, |p| p[22] = 200);
    let f = RawFrame::parse(&bytes).unwrap();
    assert!(n.on_frame(0.0, &f, 0).replies.is_empty());
    assert_eq!(n.drops().undecodable, 1);
}

#[test]
fn a_flood_of_list_requests_sends_each_value_once_and_is_counted() {
    let mut n = node();
    // A thousand requests from one requester within one step: one list.
    for _ in 0..1000 {
        assert!(send(&mut n, &list(), 190).is_empty());
    }
    let out = steps(&mut n, 50);
    assert_eq!(values(&out).len(), PARAMS.len());
    let c = n.params();
    assert_eq!((c.lists, c.lists_coalesced, c.lists_refused), (1, 999, 0));
    // Requests from twenty requesters at once: MAX_LISTS lists, the rest refused.
    let mut n = node();
    for compid in 0..20u8 {
        for _ in 0..50 {
            send(&mut n, &list(), 100 + compid);
        }
    }
    let out = steps(&mut n, 50);
    assert_eq!(values(&out).len(), MAX_LISTS * PARAMS.len());
    assert!(out
        .iter()
        .all(|s| s.iter().filter_map(value_of).count() <= MAX_LISTS));
    let c = n.params();
    assert_eq!(
        (c.lists, c.lists_refused, c.lists_coalesced),
        (MAX_LISTS as u64, 12 * 50, MAX_LISTS as u64 * 49)
    );
    // The contract telemetry went out on its schedule all along.
    let positions = out
        .iter()
        .flatten()
        .filter(|m| matches!(m, MavMessage::LOCAL_POSITION_NED(_)))
        .count();
    assert_eq!(positions, 3, "at 0, 20 and 40 ms");
    // Once done, a requester can list again.
    send(&mut n, &list(), 100);
    assert_eq!(values(&steps(&mut n, 20)).len(), PARAMS.len());
}

#[test]
#[allow(deprecated)] // GET_MESSAGE_INTERVAL: tools still send it
fn stream_commands_get_one_ack_then_their_answer() {
    let mut n = node();
    let m = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: 33.0, // GLOBAL_POSITION_INT, 10 Hz by default
        command: MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL,
        target_system: 2,
        target_component: 1,
        ..Default::default()
    });
    let r = send(&mut n, &m, 190);
    assert_eq!(r.len(), 2, "{r:?}");
    match (&r[0], &r[1]) {
        (MavMessage::COMMAND_ACK(a), MavMessage::MESSAGE_INTERVAL(i)) => {
            assert_eq!(a.result, MavResult::MAV_RESULT_ACCEPTED);
            assert_eq!((a.target_system, a.target_component), (245, 190));
            assert_eq!((i.message_id, i.interval_us), (33, 100_000));
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(n.commands().accepted, 1);
}

#[test]
fn a_parameter_that_makes_the_controller_run_away_brakes_and_holds_and_says_so() {
    use proto::contract::{Heartbeat, VehicleStatus};
    use proto::dialect::MavSeverity;
    let sp = TargetSetpoint {
        time_of_validity_ms: 0,
        target_system: 2,
        position: [0.0, 2.0],
        velocity: [0.0, 0.0],
    };
    for (name, value) in [
        ("STA_K1_1", 1e4),
        ("STA_LAMBDA_1", 1e4),
        ("NOM_MASS", 1e4),
        ("NOM_INERTIA", 1e4),
    ] {
        let mut n = node();
        // In range, so taken (PARAM_VALUE, no PARAM_ERROR).
        assert_eq!(send(&mut n, &real(name, value), 190).len(), 1, "{name}");
        let mut said = Vec::new();
        let mut last_heartbeat = None;
        // Setpoints at 50 Hz for 3 s, as the ground station sends them.
        for i in 0..3000 {
            if i % 20 == 0 {
                let f = RawFrame::parse(&encode_v2(&sp.encode(), 255, 190, 0)).unwrap();
                n.on_frame(n.time(), &f, 0);
            }
            for m in steps(&mut n, 1).into_iter().flatten() {
                match &m {
                    MavMessage::STATUSTEXT(d) => {
                        said.push((d.severity, d.text.to_str().unwrap().to_string()))
                    }
                    MavMessage::HEARTBEAT(_) => {
                        last_heartbeat = Some(Heartbeat::decode(&m).unwrap())
                    }
                    _ => {}
                }
            }
        }
        let why = n.runtime().diverged().map(str::to_string);
        assert!(why.is_some(), "{name} = {value}: not caught");
        let z = n.vehicle().zeta();
        let far = z[0].hypot(z[1]);
        // The step that ran away never happened: it stands near its start (1.41 m out) and
        // its 2 m setpoint, not kilometres off.
        assert!(far < 3.0, "{name}: braked only at {far:.3e} m");
        assert_eq!((z[2], z[3]), (0.0, 0.0), "{name}: braked");
        // Said once (in 50-byte chunks when longer, as ArduPilot sends them), CRITICAL.
        let text: String = said.iter().map(|(_, t)| t.as_str()).collect();
        assert!(
            said.iter()
                .all(|(sev, _)| *sev == MavSeverity::MAV_SEVERITY_CRITICAL),
            "{said:?}"
        );
        assert_eq!(text.matches("Diverged (").count(), 1, "{name}: {said:?}");
        assert!(text.ends_with("): braking and holding"), "{text}");
        // The heartbeat: a failsafe hold (HOLD, CRITICAL), which the ground station reports.
        assert_eq!(
            last_heartbeat,
            Some(Heartbeat::Vehicle(VehicleStatus::formation(
                VehicleMode::Holding
            ))),
            "{name}"
        );
        println!("{name} = {value:e}: {} at {far:.3} m", why.unwrap());
    }
}
