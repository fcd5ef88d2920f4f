//! The stock autopilot profiles (`vehicle-sim --autopilot ardupilot-rover|px4`) and the fault
//! flags, through the node's wire interface: what a ground station sees and what it can do.

use proto::autopilot::{ardupilot_rover as apr, px4, Autopilot};
use proto::dialect::{
    MavAutopilot, MavCmd, MavFrame, MavModeFlag, MavResult, MavType, PositionTargetTypemask,
    COMMAND_LONG_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use proto::frame::{encode_v2, RawFrame};
use proto::MavMessage;
use vehicle_sim::node::{NodeConfig, VehicleNode};
use vehicle_sim::paper_robot;
use vehicle_sim::stock::{FaultOn, Faults, Takeover};

const GCS: u8 = 255;

fn node(autopilot: Autopilot, faults: Faults) -> VehicleNode {
    let cfg = NodeConfig {
        system_id: 2,
        autopilot,
        faults,
        ..NodeConfig::default()
    };
    VehicleNode::new(&paper_robot(1).unwrap(), &cfg, 0)
}

fn decode(frames: &[Vec<u8>]) -> Vec<MavMessage> {
    frames
        .iter()
        .map(|b| RawFrame::parse(b).unwrap().decode().unwrap())
        .collect()
}

/// Sends `m` from the ground station now; the decoded replies.
fn send(n: &mut VehicleNode, m: &MavMessage) -> Vec<MavMessage> {
    let t = n.time();
    let f = RawFrame::parse(&encode_v2(m, GCS, 190, 0)).unwrap();
    decode(&n.on_frame(t, &f, 0).replies)
}

/// Steps for `secs`, calling `each` before every step; everything sent, with its time.
fn run(
    n: &mut VehicleNode,
    secs: f64,
    mut each: impl FnMut(&mut VehicleNode, f64),
) -> Vec<(f64, MavMessage)> {
    let end = n.time() + secs;
    let mut all = Vec::new();
    while n.time() < end - 1e-9 {
        let t = n.time();
        each(n, t);
        let mut out = Vec::new();
        n.step(0, &mut out);
        all.extend(decode(&out).into_iter().map(|m| (t, m)));
    }
    all
}

fn command(c: MavCmd, p: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command: c,
        target_system: 2,
        target_component: 1,
        confirmation: 0,
    })
}

fn ack(replies: &[MavMessage]) -> MavResult {
    match replies {
        [MavMessage::COMMAND_ACK(a)] => a.result,
        other => panic!("expected one COMMAND_ACK, got {other:?}"),
    }
}

fn set_mode(main: f32, sub: f32) -> MavMessage {
    command(
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, main, sub, 0.0, 0.0, 0.0, 0.0],
    )
}

fn arm() -> MavMessage {
    command(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

fn target(mask: u16, pos: [f32; 2], vel: [f32; 2]) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: 0,
        x: pos[0],
        y: pos[1],
        z: 0.0,
        vx: vel[0],
        vy: vel[1],
        vz: 0.0,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: 0.0,
        yaw_rate: 0.0,
        type_mask: PositionTargetTypemask::from_bits_truncate(mask),
        target_system: 2,
        target_component: 1,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
}

/// The last heartbeat's (autopilot, type, custom_mode, armed).
fn last_heartbeat(msgs: &[(f64, MavMessage)]) -> (MavAutopilot, MavType, u32, bool) {
    msgs.iter()
        .rev()
        .find_map(|(_, m)| match m {
            MavMessage::HEARTBEAT(h) => Some((
                h.autopilot,
                h.mavtype,
                h.custom_mode,
                h.base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            )),
            _ => None,
        })
        .expect("a heartbeat")
}

fn texts(msgs: &[(f64, MavMessage)]) -> Vec<(f64, String)> {
    msgs.iter()
        .filter_map(|(t, m)| match m {
            MavMessage::STATUSTEXT(s) => Some((*t, s.text.to_str().unwrap_or("").to_string())),
            _ => None,
        })
        .collect()
}

fn count(msgs: &[(f64, MavMessage)], id: u32) -> usize {
    msgs.iter()
        .filter(|(_, m)| {
            let mid = match m {
                MavMessage::GLOBAL_POSITION_INT(_) => 33,
                MavMessage::LOCAL_POSITION_NED(_) => 32,
                MavMessage::ATTITUDE(_) => 30,
                MavMessage::DEBUG_VECT(_) => 250,
                MavMessage::POSITION_TARGET_LOCAL_NED(_) => 85,
                _ => u32::MAX,
            };
            mid == id
        })
        .count()
}

#[test]
fn ardupilot_rover_boots_disarmed_in_hold_and_takes_guided_then_arming() {
    let mut n = node(Autopilot::ArdupilotRover, Faults::default());
    let boot = run(&mut n, 1.0, |_, _| {});
    assert_eq!(
        last_heartbeat(&boot),
        (
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            MavType::MAV_TYPE_GROUND_ROVER,
            apr::HOLD,
            false
        )
    );
    // Its streams at 4 Hz, none of our own contract's extra messages.
    assert!((3..=5).contains(&count(&boot, 33)), "GLOBAL_POSITION_INT");
    assert!((3..=5).contains(&count(&boot, 30)), "ATTITUDE");
    assert_eq!(
        count(&boot, 250) + count(&boot, 85),
        0,
        "no DEBUG_VECT, no target"
    );
    // Unknown mode numbers are refused; GUIDED and arming acknowledged.
    assert_eq!(
        ack(&send(&mut n, &set_mode(99.0, 0.0))),
        MavResult::MAV_RESULT_DENIED
    );
    assert_eq!(
        ack(&send(&mut n, &set_mode(apr::GUIDED as f32, 0.0))),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(ack(&send(&mut n, &arm())), MavResult::MAV_RESULT_ACCEPTED);
    let after = run(&mut n, 0.1, |_, _| {});
    let hb = last_heartbeat(&after);
    assert_eq!((hb.2, hb.3), (apr::GUIDED, true));
}

#[test]
fn ardupilot_velocity_target_drives_then_stops_after_three_seconds() {
    let mut n = node(Autopilot::ArdupilotRover, Faults::default());
    // Outside GUIDED a target is ignored.
    send(
        &mut n,
        &target(apr::VELOCITY_TYPE_MASK, [0.0; 2], [0.2, 0.0]),
    );
    assert_eq!(n.stock().unwrap().counters.ignored_targets, 1);
    send(&mut n, &set_mode(apr::GUIDED as f32, 0.0));
    send(&mut n, &arm());
    let x0 = n.vehicle().state().x;
    // 10 Hz velocity targets north for 3 s: heading and speed.
    let mut next = 0.0;
    run(&mut n, 3.0, |n, t| {
        if t >= next {
            send(n, &target(apr::VELOCITY_TYPE_MASK, [0.0; 2], [0.2, 0.0]));
            next += 0.1;
        }
    });
    let moved = n.vehicle().state().x - x0;
    assert!(moved > 0.2, "moved {moved} m north");
    assert!(n.vehicle().state().v > 0.1);
    // Then nothing: after 3 s the rover says so and stops, still in GUIDED.
    let quiet = run(&mut n, 5.0, |_, _| {});
    let said = texts(&quiet);
    assert!(
        said.iter()
            .any(|(_, s)| s == "target not received last 3secs, stopping"),
        "{said:?}"
    );
    assert_eq!(n.stock().unwrap().counters.velocity_timeouts, 1);
    assert!(
        n.vehicle().state().v.abs() < 0.02,
        "v {}",
        n.vehicle().state().v
    );
    assert_eq!(last_heartbeat(&quiet).2, apr::GUIDED);
}

#[test]
fn ardupilot_refuses_a_target_whose_acceleration_is_not_ignored() {
    let mut n = node(Autopilot::ArdupilotRover, Faults::default());
    send(&mut n, &set_mode(apr::GUIDED as f32, 0.0));
    send(
        &mut n,
        &target(px4::POS_VEL_ACC_TYPE_MASK, [1.0, 1.0], [0.1, 0.0]),
    );
    let out = run(&mut n, 0.01, |_, _| {});
    assert_eq!(n.stock().unwrap().counters.refused_targets, 1);
    assert_eq!(n.stock().unwrap().counters.targets, 0);
    assert!(texts(&out)
        .iter()
        .any(|(_, s)| s == "acc ignore must be set"));
    // A position target is taken alone and driven to.
    send(&mut n, &arm());
    send(&mut n, &target(0x0DF8, [-0.5, 1.0], [0.0, 0.0]));
    assert_eq!(n.stock().unwrap().counters.targets, 1);
    run(&mut n, 20.0, |_, _| {});
    let s = n.vehicle().state();
    let d = ((s.x + 0.5).powi(2) + (s.y - 1.0).powi(2)).sqrt();
    let d0 = (0.5f64.powi(2)).sqrt();
    assert!(d < d0, "distance to the location {d} (started {d0})");
}

#[test]
fn px4_refuses_offboard_before_the_stream_and_leaves_it_when_setpoints_stop() {
    let mut n = node(Autopilot::Px4, Faults::default());
    let boot = run(&mut n, 0.5, |_, _| {});
    let hold = px4::custom_mode(px4::MAIN_AUTO, px4::SUB_AUTO_LOITER);
    let hb = last_heartbeat(&boot);
    assert_eq!(
        (hb.0, hb.1, hb.2, hb.3),
        (
            MavAutopilot::MAV_AUTOPILOT_PX4,
            MavType::MAV_TYPE_GROUND_ROVER,
            hold,
            false
        )
    );
    let offboard = set_mode(px4::MAIN_OFFBOARD as f32, 0.0);
    assert_eq!(
        ack(&send(&mut n, &offboard)),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    assert_eq!(n.stock().unwrap().counters.offboard_refused, 1);
    // Half a second of 10 Hz setpoints is not enough; a second and a bit is.
    let sp = target(px4::POS_VEL_ACC_TYPE_MASK, [-1.0, 1.0], [0.0, 0.0]);
    let mut next = n.time();
    let mut stream = |n: &mut VehicleNode, t: f64| {
        if t >= next {
            send(n, &sp);
            next += 0.1;
        }
    };
    run(&mut n, 0.5, &mut stream);
    assert_eq!(
        ack(&send(&mut n, &offboard)),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    run(&mut n, 0.65, &mut stream);
    assert_eq!(
        ack(&send(&mut n, &offboard)),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(ack(&send(&mut n, &arm())), MavResult::MAV_RESULT_ACCEPTED);
    let on = run(&mut n, 0.5, &mut stream);
    assert_eq!(
        last_heartbeat(&on).2,
        px4::custom_mode(px4::MAIN_OFFBOARD, 0)
    );
    // Setpoints stop: HOLD after COM_OF_LOSS_T = 1 s, not before.
    let off = run(&mut n, 2.0, |_, _| {});
    let left = off
        .iter()
        .find_map(|(t, m)| match m {
            MavMessage::HEARTBEAT(h) if h.custom_mode == hold => Some(*t),
            _ => None,
        })
        .expect("back in HOLD");
    let last_sp = next - 0.1;
    assert!(
        left - last_sp > 1.0 && left - last_sp < 1.1,
        "left Offboard {} s after the last setpoint",
        left - last_sp
    );
    assert_eq!(n.stock().unwrap().counters.offboard_lost, 1);
}

#[test]
fn fault_flags_refuse_ack_only_and_take_over() {
    let refuse = Faults {
        refuse: vec![FaultOn::Arm],
        ..Faults::default()
    };
    let mut n = node(Autopilot::ArdupilotRover, refuse);
    assert_eq!(ack(&send(&mut n, &arm())), MavResult::MAV_RESULT_DENIED);
    assert!(!n.runtime().armed());
    let ack_only = Faults {
        ack_only: vec![FaultOn::Mode],
        ..Faults::default()
    };
    let mut n = node(Autopilot::ArdupilotRover, ack_only);
    assert_eq!(
        ack(&send(&mut n, &set_mode(apr::GUIDED as f32, 0.0))),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(last_heartbeat(&run(&mut n, 1.1, |_, _| {})).2, apr::HOLD);
    let takeover = Faults {
        takeover: Some(Takeover {
            at: 1.0,
            back: Some(2.0),
        }),
        ..Faults::default()
    };
    let mut n = node(Autopilot::ArdupilotRover, takeover);
    send(&mut n, &set_mode(apr::GUIDED as f32, 0.0));
    let msgs = run(&mut n, 3.0, |_, _| {});
    let modes: Vec<(f64, u32)> = msgs
        .iter()
        .filter_map(|(t, m)| match m {
            MavMessage::HEARTBEAT(h) => Some((*t, h.custom_mode)),
            _ => None,
        })
        .collect();
    let first = |mode: u32| modes.iter().find(|(_, m)| *m == mode).map(|(t, _)| *t);
    assert_eq!(first(apr::MANUAL), Some(1.0), "{modes:?}");
    let back = modes
        .iter()
        .find(|(t, m)| *t > 1.0 && *m == apr::GUIDED)
        .map(|(t, _)| *t);
    assert_eq!(back, Some(2.0), "{modes:?}");
}

#[test]
fn stream_rates_follow_set_message_interval_and_request_data_stream() {
    let mut n = node(Autopilot::ArdupilotRover, Faults::default());
    let r = send(
        &mut n,
        &command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [33.0, 50_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ),
    );
    assert_eq!(ack(&r), MavResult::MAV_RESULT_ACCEPTED);
    let r = send(
        &mut n,
        &command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [250.0, 50_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ),
    );
    assert_eq!(
        ack(&r),
        MavResult::MAV_RESULT_DENIED,
        "no DEBUG_VECT to set"
    );
    let fast = run(&mut n, 1.0, |_, _| {});
    assert_eq!(count(&fast, 33), 20);
    #[allow(deprecated)]
    let stop = MavMessage::REQUEST_DATA_STREAM(proto::dialect::REQUEST_DATA_STREAM_DATA {
        req_message_rate: 0,
        target_system: 2,
        target_component: 1,
        req_stream_id: proto::dialect::MavDataStream::MAV_DATA_STREAM_POSITION,
        start_stop: 0,
    });
    send(&mut n, &stop);
    let quiet = run(&mut n, 1.0, |_, _| {});
    assert_eq!(count(&quiet, 33) + count(&quiet, 32), 0);
    assert!(count(&quiet, 30) >= 3, "ATTITUDE is another group");
}
