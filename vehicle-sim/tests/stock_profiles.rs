//! The stock autopilot profiles (`vehicle-sim --autopilot ardupilot-rover|px4`) and the fault
//! flags, through the node's wire interface: what a ground station sees and what it can do.

use proto::autopilot::{ardupilot_rover as apr, px4, Autopilot};
use proto::contract::TargetSetpoint;
use proto::dialect::{
    MavAutopilot, MavCmd, MavModeFlag, MavResult, MavType, PositionTargetTypemask,
    COMMAND_LONG_DATA, HEARTBEAT_DATA,
};
use proto::frame::{encode_v2, RawFrame};
use proto::MavMessage;
use vehicle_sim::node::{NodeConfig, VehicleNode};
use vehicle_sim::paper_robot;
use vehicle_sim::stock::{FaultOn, Faults, Takeover};

const GCS: u8 = 255;

/// A stock profile ready at once (`--armable-after 0`): the tests of what it does once up.
fn node(autopilot: Autopilot, faults: Faults) -> VehicleNode {
    node_booting(autopilot, faults, Some(0.0))
}

/// A stock profile that boots as `armable_after` says (None: as its firmware was measured).
fn node_booting(autopilot: Autopilot, faults: Faults, armable_after: Option<f64>) -> VehicleNode {
    let cfg = NodeConfig {
        system_id: 2,
        autopilot,
        faults,
        armable_after,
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

/// Sends command `m` from the ground station now; its acknowledgement's result.
fn ask(n: &mut VehicleNode, m: &MavMessage) -> MavResult {
    ack(&send(n, m))
}

/// A ground station's setpoint stream: `msg` every `period` from `next` on.
struct Stream {
    msg: MavMessage,
    period: f64,
    next: f64,
}

impl Stream {
    /// Sends `msg` when it is due at `t` (a step function for [`run`]).
    fn tick(&mut self, n: &mut VehicleNode, t: f64) {
        if t >= self.next {
            send(n, &self.msg);
            self.next += self.period;
        }
    }

    /// When the last one was sent.
    fn last_sent(&self) -> f64 {
        self.next - self.period
    }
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

/// SET_MESSAGE_INTERVAL of message `id` to `interval_us`.
fn interval(id: f32, interval_us: f32) -> MavMessage {
    command(
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [id, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// REQUEST_DATA_STREAM stopping `stream`.
#[allow(deprecated)]
fn stop_stream(stream: proto::dialect::MavDataStream) -> MavMessage {
    MavMessage::REQUEST_DATA_STREAM(proto::dialect::REQUEST_DATA_STREAM_DATA {
        req_message_rate: 0,
        target_system: 2,
        target_component: 1,
        req_stream_id: stream,
        start_stop: 0,
    })
}

fn arm() -> MavMessage {
    command(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// A SET_POSITION_TARGET_LOCAL_NED for vehicle 2 (component 1) with type mask `mask`.
fn target(mask: u16, pos: [f32; 2], vel: [f32; 2]) -> MavMessage {
    let mut m = TargetSetpoint {
        time_of_validity_ms: 0,
        target_system: 2,
        position: pos.map(f64::from),
        velocity: vel.map(f64::from),
    }
    .encode();
    if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = &mut m {
        d.type_mask = PositionTargetTypemask::from_bits_truncate(mask);
    }
    m
}

fn armed(h: &HEARTBEAT_DATA) -> bool {
    h.base_mode
        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
}

/// Every heartbeat's (time, custom_mode, armed).
fn heartbeats(msgs: &[(f64, MavMessage)]) -> Vec<(f64, u32, bool)> {
    msgs.iter()
        .filter_map(|(t, m)| match m {
            MavMessage::HEARTBEAT(h) => Some((*t, h.custom_mode, armed(h))),
            _ => None,
        })
        .collect()
}

/// Every heartbeat's (time, custom_mode).
fn modes(msgs: &[(f64, MavMessage)]) -> Vec<(f64, u32)> {
    heartbeats(msgs)
        .into_iter()
        .map(|(t, m, _)| (t, m))
        .collect()
}

/// The last heartbeat's (autopilot, type, custom_mode, armed).
fn last_heartbeat(msgs: &[(f64, MavMessage)]) -> (MavAutopilot, MavType, u32, bool) {
    msgs.iter()
        .rev()
        .find_map(|(_, m)| match m {
            MavMessage::HEARTBEAT(h) => Some((h.autopilot, h.mavtype, h.custom_mode, armed(h))),
            _ => None,
        })
        .expect("a heartbeat")
}

/// When the first message that `is` holds of was sent.
fn first_at(msgs: &[(f64, MavMessage)], is: impl Fn(&MavMessage) -> bool) -> Option<f64> {
    msgs.iter().find(|(_, m)| is(m)).map(|(t, _)| *t)
}

/// Every STATUSTEXT's text, chunks (a shared non-zero id) joined.
fn texts(msgs: &[(f64, MavMessage)]) -> Vec<(f64, String)> {
    let mut out: Vec<(f64, String)> = Vec::new();
    let mut open: Option<u16> = None;
    for (t, m) in msgs {
        if let MavMessage::STATUSTEXT(s) = m {
            let part = s.text.to_str().unwrap_or("").to_string();
            match (s.id, open) {
                (0, _) => {
                    open = None;
                    out.push((*t, part));
                }
                (id, Some(o)) if id == o => out.last_mut().unwrap().1.push_str(&part),
                (id, _) => {
                    open = Some(id);
                    out.push((*t, part));
                }
            }
        }
    }
    out
}

/// Asserts that one of the STATUSTEXTs among `msgs` is `text`.
fn assert_said(msgs: &[(f64, MavMessage)], text: &str) {
    let said = texts(msgs);
    assert!(said.iter().any(|(_, s)| s == text), "{text:?} in {said:?}");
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
fn ardupilot_rover_boots_as_its_sitl_was_measured_to() {
    let mut n = node_booting(Autopilot::ArdupilotRover, Faults::default(), None);
    let boot = vehicle_sim::stock::StockBoot::ARDUPILOT;
    let mut arms = Vec::new();
    let msgs = run(&mut n, 43.0, |n, t| {
        // An arming request every second, as a ground station retries.
        if (t * 1000.0).round() as u64 % 1000 == 500 {
            arms.push((t, ask(n, &arm())));
        }
    });
    let modes = modes(&msgs);
    assert_eq!(modes[0], (0.0, apr::INITIALISING));
    let manual = modes.iter().find(|(_, m)| *m == apr::MANUAL).unwrap().0;
    assert!((manual - boot.initialised).abs() < 0.01, "{modes:?}");
    // No position before the GPS fix: latitude and longitude 0.
    let fix = first_at(
        &msgs,
        |m| matches!(m, MavMessage::GLOBAL_POSITION_INT(g) if g.lat != 0),
    )
    .unwrap();
    assert!(fix >= boot.fix && fix < boot.fix + 1.01, "{fix}");
    // Arming refused with the firmware's words until its EKF is active, then taken.
    for (t, result) in &arms {
        let want = if *t < boot.armable {
            MavResult::MAV_RESULT_FAILED
        } else {
            MavResult::MAV_RESULT_ACCEPTED
        };
        assert_eq!(*result, want, "at {t}");
    }
    let said = texts(&msgs);
    let first = |s: &str| said.iter().find(|(_, x)| x == s).map(|(t, _)| *t);
    assert!(first("Arm: AHRS: waiting for home").unwrap() < boot.fix);
    assert!(first("Arm: AHRS: not using configured AHRS type").unwrap() > boot.fix);
    assert!((first("AHRS: EKF3 active").unwrap() - boot.armable).abs() < 0.01);
    // SYS_STATUS's pre-arm bit passes earlier than arming does, as on the firmware.
    let prearm = first_at(&msgs, |m| {
        matches!(m, MavMessage::SYS_STATUS(d) if d.onboard_control_sensors_health
                    .contains(proto::dialect::MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK))
    })
    .unwrap();
    assert!(
        prearm >= boot.prearm_healthy && prearm < boot.armable,
        "{prearm}"
    );
    // A mode set while INITIALISING is replaced by MANUAL when the boot ends.
    let mut n = node_booting(Autopilot::ArdupilotRover, Faults::default(), None);
    assert_eq!(
        ask(&mut n, &set_mode(apr::GUIDED as f32, 0.0)),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(last_heartbeat(&run(&mut n, 2.0, |_, _| {})).2, apr::MANUAL);
}

#[test]
fn ardupilot_rover_once_up_takes_guided_then_arming() {
    let mut n = node(Autopilot::ArdupilotRover, Faults::default());
    let boot = run(&mut n, 3.0, |_, _| {});
    assert_eq!(
        last_heartbeat(&boot),
        (
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            MavType::MAV_TYPE_GROUND_ROVER,
            apr::MANUAL,
            false
        )
    );
    // Its streams at the SITL's 1 Hz, none of our own contract's extra messages.
    assert!((2..=4).contains(&count(&boot, 33)), "GLOBAL_POSITION_INT");
    assert!((2..=4).contains(&count(&boot, 30)), "ATTITUDE");
    assert_eq!(
        count(&boot, 250) + count(&boot, 85),
        0,
        "no DEBUG_VECT, no target"
    );
    // Unknown mode numbers are refused; GUIDED and arming acknowledged.
    assert_eq!(
        ask(&mut n, &set_mode(99.0, 0.0)),
        MavResult::MAV_RESULT_DENIED
    );
    assert_eq!(
        ask(&mut n, &set_mode(apr::GUIDED as f32, 0.0)),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(ask(&mut n, &arm()), MavResult::MAV_RESULT_ACCEPTED);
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
    let mut stream = Stream {
        msg: target(apr::VELOCITY_TYPE_MASK, [0.0; 2], [0.2, 0.0]),
        period: 0.1,
        next: 0.0,
    };
    run(&mut n, 3.0, |n, t| stream.tick(n, t));
    let moved = n.vehicle().state().x - x0;
    assert!(moved > 0.2, "moved {moved} m north");
    assert!(n.vehicle().state().v > 0.1);
    // Then nothing: after 3 s the rover says so and stops, still in GUIDED.
    let quiet = run(&mut n, 5.0, |_, _| {});
    assert_said(&quiet, "target not received last 3secs, stopping");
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
    assert_said(&out, "acc ignore must be set");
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
        ask(&mut n, &offboard),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    assert_eq!(n.stock().unwrap().counters.offboard_refused, 1);
    // Half a second of 10 Hz setpoints is not enough; a second and a bit is.
    let mut stream = Stream {
        msg: target(px4::POS_VEL_ACC_TYPE_MASK, [-1.0, 1.0], [0.0, 0.0]),
        period: 0.1,
        next: n.time(),
    };
    run(&mut n, 0.5, |n, t| stream.tick(n, t));
    assert_eq!(
        ask(&mut n, &offboard),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    run(&mut n, 0.65, |n, t| stream.tick(n, t));
    assert_eq!(ask(&mut n, &offboard), MavResult::MAV_RESULT_ACCEPTED);
    // Its Offboard-loss action set to Hold, as the ground station does (an INT32, bytewise).
    let set = send(&mut n, &param_set("COM_OBL_RC_ACT", 5));
    assert_eq!(
        param_values(&set),
        vec![("COM_OBL_RC_ACT".to_string(), 5.0)]
    );
    assert_eq!(ask(&mut n, &arm()), MavResult::MAV_RESULT_ACCEPTED);
    let on = run(&mut n, 0.5, |n, t| stream.tick(n, t));
    assert_eq!(
        last_heartbeat(&on).2,
        px4::custom_mode(px4::MAIN_OFFBOARD, 0)
    );
    // Setpoints stop: HOLD after COM_OF_LOSS_T = 1 s, not before.
    let off = run(&mut n, 2.0, |_, _| {});
    let left = first_at(
        &off,
        |m| matches!(m, MavMessage::HEARTBEAT(h) if h.custom_mode == hold),
    )
    .expect("back in HOLD");
    let last_sp = stream.last_sent();
    assert!(
        left - last_sp > 1.0 && left - last_sp < 1.1,
        "left Offboard {} s after the last setpoint",
        left - last_sp
    );
    assert_eq!(n.stock().unwrap().counters.offboard_lost, 1);
    assert!(n.runtime().armed(), "Hold stays armed");
}

/// A param_id: `name`, NUL-padded.
fn param_id(name: &str) -> [u8; 16] {
    let mut id = [0u8; 16];
    id[..name.len()].copy_from_slice(name.as_bytes());
    id
}

fn param_read(name: &str) -> MavMessage {
    MavMessage::PARAM_REQUEST_READ(proto::dialect::PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: 2,
        target_component: 1,
        param_id: param_id(name).into(),
    })
}

/// PARAM_SET of a PX4 INT32, its bits in the float.
fn param_set(name: &str, value: i32) -> MavMessage {
    MavMessage::PARAM_SET(proto::dialect::PARAM_SET_DATA {
        param_value: f32::from_bits(value as u32),
        target_system: 2,
        target_component: 1,
        param_id: param_id(name).into(),
        param_type: proto::dialect::MavParamType::MAV_PARAM_TYPE_INT32,
    })
}

/// The PARAM_VALUEs among `msgs`, PX4's integers read bytewise.
fn param_values(msgs: &[MavMessage]) -> Vec<(String, f64)> {
    use proto::dialect::MavParamType as T;
    msgs.iter()
        .filter_map(|m| match m {
            MavMessage::PARAM_VALUE(d) => {
                let name: String = d
                    .param_id
                    .iter()
                    .take_while(|b| **b != 0)
                    .map(|b| *b as char)
                    .collect();
                let v = match d.param_type {
                    T::MAV_PARAM_TYPE_REAL32 => f64::from(d.param_value),
                    _ => f64::from(d.param_value.to_bits() as i32),
                };
                Some((name, v))
            }
            _ => None,
        })
        .collect()
}

#[test]
fn px4_answers_its_failsafe_parameters_and_streams_as_its_sitl() {
    let mut n = node(Autopilot::Px4, Faults::default());
    // COM_OF_LOSS_T, COM_OBL_RC_ACT, NAV_RCL_ACT, NAV_DLL_ACT, COM_DL_LOSS_T: PX4's defaults.
    let mut read = Vec::new();
    for name in [
        "COM_OF_LOSS_T",
        "COM_OBL_RC_ACT",
        "NAV_RCL_ACT",
        "NAV_DLL_ACT",
        "COM_DL_LOSS_T",
    ] {
        read.extend(param_values(&send(&mut n, &param_read(name))));
    }
    let want: Vec<(String, f64)> = [
        ("COM_OF_LOSS_T", 1.0),
        ("COM_OBL_RC_ACT", 0.0),
        ("NAV_RCL_ACT", 2.0),
        ("NAV_DLL_ACT", 0.0),
        ("COM_DL_LOSS_T", 10.0),
    ]
    .iter()
    .map(|(n, v)| (n.to_string(), *v))
    .collect();
    assert_eq!(read, want);
    // GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ATTITUDE at 50 Hz from boot, as PX4 SITL's
    // ground-station link.
    let boot = run(&mut n, 1.0, |_, _| {});
    for id in [33, 32, 30] {
        assert_eq!(count(&boot, id), 50, "message {id}");
    }
    // An interval of 0 is the mode's default (ATTITUDE 15 Hz); what it cannot do is FAILED.
    assert_eq!(
        ask(&mut n, &interval(30.0, 0.0)),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(count(&run(&mut n, 1.0, |_, _| {}), 30), 15);
    for p in [
        [250.0, 50_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, 1e6, 0.0, 0.0, 0.0, 0.0, 0.0],
        [33.0, 50_000.0, 0.0, 0.0, 0.0, 0.0, 1.0],
    ] {
        let r = ask(&mut n, &command(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, p));
        assert_eq!(r, MavResult::MAV_RESULT_FAILED, "{p:?}");
    }
    // REQUEST_DATA_STREAM changes nothing.
    #[allow(deprecated)]
    let stop = stop_stream(proto::dialect::MavDataStream::MAV_DATA_STREAM_ALL);
    send(&mut n, &stop);
    assert_eq!(count(&run(&mut n, 1.0, |_, _| {}), 33), 50);
}

#[test]
fn px4_with_its_default_failsafe_returns_home_and_disarms_when_offboard_is_lost() {
    let mut n = node(Autopilot::Px4, Faults::default());
    let home = n.runtime().vehicle().zeta();
    // A target 3 m ahead: Offboard drives there.
    let mut stream = Stream {
        msg: target(
            px4::POS_VEL_ACC_TYPE_MASK,
            [home[0] as f32 + 3.0, home[1] as f32],
            [0.0, 0.0],
        ),
        period: 0.02,
        next: n.time(),
    };
    run(&mut n, 1.2, |n, t| stream.tick(n, t));
    assert_eq!(
        ask(&mut n, &set_mode(px4::MAIN_OFFBOARD as f32, 0.0)),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(ask(&mut n, &arm()), MavResult::MAV_RESULT_ACCEPTED);
    run(&mut n, 4.0, |n, t| stream.tick(n, t));
    let away = n.runtime().vehicle().zeta();
    assert!(
        away[0] - home[0] > 1.5,
        "drove towards the target: {away:?}"
    );
    // Setpoints stop: COM_OBL_RC_ACT 0 without an RC falls to NAV_RCL_ACT 2, Return: AUTO.RTL
    // after COM_OF_LOSS_T, back to where it booted, disarmed 2.5 s after it got there, the
    // heartbeat in the mode it was in before (OFFBOARD, as the SIH rover showed).
    let rtl = px4::custom_mode(px4::MAIN_AUTO, px4::SUB_AUTO_RTL);
    let after = run(&mut n, 20.0, |_, _| {});
    let modes = heartbeats(&after);
    let returned = modes.iter().find(|(_, m, _)| *m == rtl).expect("AUTO.RTL");
    let last_sp = stream.last_sent();
    assert!(
        (1.0..1.1).contains(&(returned.0 - last_sp)),
        "{modes:?} after {last_sp}"
    );
    let disarmed = modes.iter().find(|(_, _, a)| !a).expect("disarmed");
    assert_eq!(
        disarmed.1,
        px4::custom_mode(px4::MAIN_OFFBOARD, 0),
        "{modes:?}"
    );
    assert!(disarmed.0 - returned.0 > 2.5, "{modes:?}");
    let z = n.runtime().vehicle().zeta();
    let from_home = (z[0] - home[0]).hypot(z[1] - home[1]);
    assert!(from_home < 0.6, "{from_home} m from home");
    assert_said(&after, "Failsafe: Offboard lost, Return");
    assert!(!n.runtime().armed());
}

#[test]
fn fault_flags_refuse_ack_only_and_take_over() {
    let refuse = Faults {
        refuse: vec![FaultOn::Arm],
        ..Faults::default()
    };
    let mut n = node(Autopilot::ArdupilotRover, refuse);
    assert_eq!(ask(&mut n, &arm()), MavResult::MAV_RESULT_DENIED);
    assert!(!n.runtime().armed());
    let ack_only = Faults {
        ack_only: vec![FaultOn::Mode],
        ..Faults::default()
    };
    let mut n = node(Autopilot::ArdupilotRover, ack_only);
    assert_eq!(
        ask(&mut n, &set_mode(apr::GUIDED as f32, 0.0)),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(last_heartbeat(&run(&mut n, 1.1, |_, _| {})).2, apr::MANUAL);
    let takeover = Faults {
        takeover: Some(Takeover {
            at: 1.0,
            back: Some(2.0),
        }),
        ..Faults::default()
    };
    let mut n = node(Autopilot::ArdupilotRover, takeover);
    send(&mut n, &set_mode(apr::GUIDED as f32, 0.0));
    let modes = modes(&run(&mut n, 3.0, |_, _| {}));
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
    assert_eq!(
        ask(&mut n, &interval(33.0, 50_000.0)),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(
        ask(&mut n, &interval(250.0, 50_000.0)),
        MavResult::MAV_RESULT_DENIED,
        "no DEBUG_VECT to set"
    );
    let fast = run(&mut n, 1.0, |_, _| {});
    assert_eq!(count(&fast, 33), 20);
    // Faster than 0.8 of ArduPilot Rover's 50 Hz loop period is refused, as the firmware
    // does, with its words; 25 ms is the fastest taken.
    assert_eq!(
        ask(&mut n, &interval(33.0, 24_999.0)),
        MavResult::MAV_RESULT_DENIED
    );
    assert_said(
        &run(&mut n, 0.01, |_, _| {}),
        "Requested rate for message ID 33 too fast. Increase SCHED_LOOP_RATE",
    );
    assert_eq!(
        ask(&mut n, &interval(33.0, 25_000.0)),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(count(&run(&mut n, 1.0, |_, _| {}), 33), 40);
    #[allow(deprecated)]
    let stop = stop_stream(proto::dialect::MavDataStream::MAV_DATA_STREAM_POSITION);
    send(&mut n, &stop);
    let quiet = run(&mut n, 3.0, |_, _| {});
    assert_eq!(count(&quiet, 33) + count(&quiet, 32), 0);
    assert!(count(&quiet, 30) >= 2, "ATTITUDE is another group");
}

fn drive(speed: f32, rate: f32) -> MavMessage {
    let mut m = target(apr::TURN_RATE_TYPE_MASK, [0.0; 2], [speed, 0.0]);
    if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = &mut m {
        d.yaw_rate = rate;
    }
    m
}

#[test]
fn ardupilot_turn_rate_and_speed_drive_forward_backward_and_turn() {
    let mut n = node(Autopilot::ArdupilotRover, Faults::default());
    send(&mut n, &set_mode(apr::GUIDED as f32, 0.0));
    send(&mut n, &arm());
    // 0.2 m/s and 0.2 rad/s for 4 s: the firmware's speed and turn-rate loops track both.
    let mut stream = Stream {
        msg: drive(0.2, 0.2),
        period: 0.02,
        next: 0.0,
    };
    run(&mut n, 4.0, |n, t| stream.tick(n, t));
    let s = *n.vehicle().state();
    assert!(
        (s.v - 0.2).abs() < 0.02 && (s.w - 0.2).abs() < 0.02,
        "{s:?}"
    );
    // Backwards: vx's sign.
    stream.msg = drive(-0.3, 0.0);
    run(&mut n, 3.0, |n, t| stream.tick(n, t));
    // (The firmware's own step to -0.3 m/s overshot to -0.33 m/s.)
    let s = *n.vehicle().state();
    assert!((s.v + 0.3).abs() < 0.06 && s.w.abs() < 0.02, "{s:?}");
    assert_eq!(n.stock().unwrap().counters.refused_targets, 0);
    // Then nothing: stopped after 3 s, as with a velocity target (to a creep against the
    // disturbance: the SITL's speed loop, ATC_SPEED_P 0.1, left the firmware itself creeping
    // at 0.02 m/s after a stop).
    run(&mut n, 5.0, |_, _| {});
    assert!(
        n.vehicle().state().v.abs() < 0.05,
        "{:?}",
        n.vehicle().state()
    );
}

// ---- ArduPilot's fence ----

/// Vertex `seq` of an inclusion polygon of `n` vertices at `ne` (north, east) [m] about the
/// SITL's home, as a ground station uploads it.
fn fence_vertex(seq: u16, n: usize, ne: [f64; 2]) -> MavMessage {
    let (lat, lon) = proto::rover::Home::SITL.to_geodetic(ne[0], ne[1]);
    MavMessage::MISSION_ITEM_INT(proto::dialect::MISSION_ITEM_INT_DATA {
        param1: n as f32,
        x: (lat * 1e7).round() as i32,
        y: (lon * 1e7).round() as i32,
        seq,
        command: MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        target_system: 2,
        target_component: 1,
        frame: proto::dialect::MavFrame::MAV_FRAME_GLOBAL,
        autocontinue: 1,
        mission_type: proto::dialect::MavMissionType::MAV_MISSION_TYPE_FENCE,
        ..Default::default()
    })
}

/// Uploads `polygon` as a FENCE, asserting each answer: MISSION_REQUEST_INT for the next
/// item, MISSION_ACK ACCEPTED after the last.
fn upload_fence(n: &mut VehicleNode, polygon: &[[f64; 2]]) {
    use proto::dialect::{MavMissionResult, MavMissionType};
    let fence = MavMissionType::MAV_MISSION_TYPE_FENCE;
    let count = MavMessage::MISSION_COUNT(proto::dialect::MISSION_COUNT_DATA {
        count: polygon.len() as u16,
        target_system: 2,
        target_component: 1,
        mission_type: fence,
        opaque_id: 0,
    });
    let mut replies = send(n, &count);
    for (k, ne) in polygon.iter().enumerate() {
        match &replies[..] {
            [MavMessage::MISSION_REQUEST_INT(r)] => {
                assert_eq!(
                    (r.seq, r.mission_type, r.target_system),
                    (k as u16, fence, GCS)
                )
            }
            other => panic!("expected a request for item {k}, got {other:?}"),
        }
        replies = send(n, &fence_vertex(k as u16, polygon.len(), *ne));
    }
    match &replies[..] {
        [MavMessage::MISSION_ACK(a)] => assert_eq!(
            (a.mavtype, a.mission_type),
            (MavMissionResult::MAV_MISSION_ACCEPTED, fence)
        ),
        other => panic!("expected the ACK, got {other:?}"),
    }
}

/// PARAM_SET `name` to `value` as type `ty` (as ArduPilot takes them: the value as a float);
/// the PARAM_VALUE echoed (value, type, index, count).
fn set_param(
    n: &mut VehicleNode,
    name: &str,
    value: f32,
    ty: proto::dialect::MavParamType,
) -> (f32, proto::dialect::MavParamType, u16, u16) {
    let m = MavMessage::PARAM_SET(proto::dialect::PARAM_SET_DATA {
        param_value: value,
        target_system: 2,
        target_component: 1,
        param_id: name.into(),
        param_type: ty,
    });
    match &send(n, &m)[..] {
        [MavMessage::PARAM_VALUE(v)] => {
            assert_eq!(v.param_id.to_str().unwrap(), name);
            (v.param_value, v.param_type, v.param_index, v.param_count)
        }
        other => panic!("expected one PARAM_VALUE, got {other:?}"),
    }
}

/// The fence the tests drive at: its north edge 5 m north of home.
const NORTH_EDGE: f64 = 5.0;
const FENCED: [[f64; 2]; 4] = [
    [-20.0, -20.0],
    [-20.0, 20.0],
    [NORTH_EDGE, 20.0],
    [NORTH_EDGE, -20.0],
];

/// A node with [`FENCED`] uploaded and enabled as the ground station enables it (TYPE 4,
/// ACTION 2, MARGIN `margin`, ENABLE 1), each echoed.
fn fenced_node(margin: f32) -> VehicleNode {
    use proto::dialect::MavParamType as T;
    let mut n = node(Autopilot::ArdupilotRover, Faults::default());
    run(&mut n, 0.1, |_, _| {});
    upload_fence(&mut n, &FENCED);
    for (name, v, ty) in [
        ("FENCE_TYPE", 4.0, T::MAV_PARAM_TYPE_INT8),
        ("FENCE_ACTION", 2.0, T::MAV_PARAM_TYPE_INT8),
        ("FENCE_MARGIN", margin, T::MAV_PARAM_TYPE_REAL32),
        ("FENCE_ENABLE", 1.0, T::MAV_PARAM_TYPE_INT8),
    ] {
        let (value, echoed, _, count) = set_param(&mut n, name, v, ty);
        assert_eq!((value, echoed, count), (v, ty, 8), "{name}");
    }
    assert!(n.stock().unwrap().fence.active());
    n
}

#[test]
fn ardupilot_takes_a_fence_upload_and_its_parameters() {
    use proto::dialect::MavParamType as T;
    let mut n = node(Autopilot::ArdupilotRover, Faults::default());
    // The firmware's defaults, read by name: off, circle and polygon, RTL, 2 m.
    let read = |n: &mut VehicleNode, name: &str| {
        let m = MavMessage::PARAM_REQUEST_READ(proto::dialect::PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: 2,
            target_component: 1,
            param_id: name.into(),
        });
        match &send(n, &m)[..] {
            [MavMessage::PARAM_VALUE(v)] => (v.param_value, v.param_type, v.param_index),
            other => panic!("expected one PARAM_VALUE, got {other:?}"),
        }
    };
    assert_eq!(
        read(&mut n, "FENCE_ENABLE"),
        (0.0, T::MAV_PARAM_TYPE_INT8, 4)
    );
    assert_eq!(read(&mut n, "FENCE_TYPE"), (6.0, T::MAV_PARAM_TYPE_INT8, 5));
    assert_eq!(
        read(&mut n, "FENCE_ACTION"),
        (1.0, T::MAV_PARAM_TYPE_INT8, 6)
    );
    assert_eq!(
        read(&mut n, "FENCE_MARGIN"),
        (2.0, T::MAV_PARAM_TYPE_REAL32, 7)
    );
    // The failsafe parameters keep their indices.
    assert_eq!(read(&mut n, "FS_ACTION"), (2.0, T::MAV_PARAM_TYPE_INT8, 3));
    // An integer is stored whole, as AP_Param stores a float set on it.
    assert_eq!(
        set_param(&mut n, "FENCE_TYPE", 4.7, T::MAV_PARAM_TYPE_INT8).0,
        4.0
    );
    assert_eq!(
        set_param(&mut n, "FENCE_MARGIN", 1.5, T::MAV_PARAM_TYPE_REAL32).0,
        1.5
    );
    assert_eq!(read(&mut n, "FENCE_MARGIN").0, 1.5);
    // Enabled with nothing uploaded, it keeps nothing; uploaded, it does.
    set_param(&mut n, "FENCE_ENABLE", 1.0, T::MAV_PARAM_TYPE_INT8);
    assert!(!n.stock().unwrap().fence.active());
    upload_fence(&mut n, &FENCED);
    assert!(n.stock().unwrap().fence.active());
    assert_eq!(n.stock().unwrap().fence.polygons()[0].len(), 4);
    // PX4's profile does not answer the mission protocol here.
    let mut px4 = node(Autopilot::Px4, Faults::default());
    let count = MavMessage::MISSION_COUNT(proto::dialect::MISSION_COUNT_DATA {
        count: 4,
        target_system: 2,
        target_component: 1,
        mission_type: proto::dialect::MavMissionType::MAV_MISSION_TYPE_FENCE,
        opaque_id: 0,
    });
    assert!(send(&mut px4, &count).is_empty());
}

/// Drives the fenced node north at 1 m/s (10 Hz GUIDED velocity targets, nothing clamping
/// them) for `secs`; the northmost position reached and the heartbeats.
fn drive_north(n: &mut VehicleNode, secs: f64) -> (f64, Vec<(f64, MavMessage)>) {
    send(n, &set_mode(apr::GUIDED as f32, 0.0));
    assert_eq!(ask(n, &arm()), MavResult::MAV_RESULT_ACCEPTED);
    let mut stream = Stream {
        msg: target(apr::VELOCITY_TYPE_MASK, [0.0; 2], [1.0, 0.0]),
        period: 0.1,
        next: n.time(),
    };
    let mut north = f64::MIN;
    let out = run(n, secs, |n, t| {
        stream.tick(n, t);
        north = north.max(n.vehicle().zeta()[0]);
    });
    (north, out)
}

#[test]
fn ardupilot_driven_at_its_fence_stops_at_the_margin_as_the_firmware_did() {
    let margin = 1.0;
    let mut n = fenced_node(margin as f32);
    let (north, out) = drive_north(&mut n, 25.0);
    let x = n.vehicle().zeta()[0];
    let inside_by = NORTH_EDGE - x;
    let v = n.vehicle().state().v;
    eprintln!(
        "fenced at {NORTH_EDGE} m, margin {margin} m: stopped at x = {x:.3} ({inside_by:.3} m \
         inside), northmost {north:.3}, v {v:.4} m/s"
    );
    // The firmware stopped FENCE_MARGIN inside (docs/rovers.md: 1.0 m of a 1 m margin),
    // never breached, and stayed armed in GUIDED.
    assert!(
        (inside_by - margin).abs() < 0.1,
        "stopped {inside_by:.3} m inside the edge (northmost {north:.3})"
    );
    assert!(NORTH_EDGE - north > margin - 0.1, "northmost {north:.3}");
    assert!(v.abs() < 0.05, "v {v}");
    assert_eq!(n.stock().unwrap().fence.counters.breaches, 0);
    let hb = last_heartbeat(&out);
    assert_eq!((hb.2, hb.3), (apr::GUIDED, true));
    // Without the fence the same drive goes past the edge.
    let mut free = node(Autopilot::ArdupilotRover, Faults::default());
    let (north, _) = drive_north(&mut free, 25.0);
    assert!(north > NORTH_EDGE + 5.0, "northmost {north:.3}");
}

#[test]
fn ardupilot_armed_outside_its_fence_is_put_in_hold() {
    // The polygon's north edge south of the rover (it starts 1 m south of home).
    let mut n = node(Autopilot::ArdupilotRover, Faults::default());
    run(&mut n, 0.1, |_, _| {});
    let south = [[-20.0, -20.0], [-20.0, 20.0], [-3.0, 20.0], [-3.0, -20.0]];
    upload_fence(&mut n, &south);
    use proto::dialect::MavParamType as T;
    set_param(&mut n, "FENCE_TYPE", 4.0, T::MAV_PARAM_TYPE_INT8);
    set_param(&mut n, "FENCE_ACTION", 2.0, T::MAV_PARAM_TYPE_INT8);
    set_param(&mut n, "FENCE_ENABLE", 1.0, T::MAV_PARAM_TYPE_INT8);
    // Disarmed, nothing acts.
    let before = run(&mut n, 1.5, |_, _| {});
    assert_eq!(last_heartbeat(&before).2, apr::MANUAL);
    let (_, out) = drive_north(&mut n, 2.0);
    let hb = last_heartbeat(&out);
    assert_eq!((hb.2, hb.3), (apr::HOLD, true), "HOLD, still armed");
    assert_eq!(n.stock().unwrap().fence.counters.breaches, 1);
    // It does not move in HOLD.
    assert!(
        n.vehicle().state().v.abs() < 0.05,
        "v {}",
        n.vehicle().state().v
    );
}
