//! What a vehicle lets in: every received frame passes here before it can move the robot.
//! A frame is obeyed only if it is authentic (signed with the shared key, when signing is on),
//! comes from the configured ground-station system id (setpoints) or from it or an operator
//! on the allow-list (commands, mode changes, parameters), is addressed to this vehicle and
//! decodes. Everything else is dropped and counted by reason, since the MAVLink library would
//! drop much of it silently. What the accepted frames ask is carried out by
//! [`crate::node::VehicleNode`] ([`crate::commands`], [`crate::params`]).

use proto::contract::{StationClock, TargetSetpoint};
use proto::dialect::{
    MavCmd, MavParamType, COMMAND_INT_DATA, COMMAND_LONG_DATA, PARAM_REQUEST_READ_DATA,
    PARAM_SET_DATA, SET_POSITION_TARGET_GLOBAL_INT_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use proto::frame::RawFrame;
use proto::signing::{Rejections, Verifier};
use proto::MavMessage;
use proto::MessageData;
use serde::Serialize;

/// Message id of COMMAND_INT.
const COMMAND_INT_ID: u32 = COMMAND_INT_DATA::ID;
/// Message id of COMMAND_LONG.
const COMMAND_LONG_ID: u32 = COMMAND_LONG_DATA::ID;

/// Frames dropped on receipt, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct DropCounters {
    /// Refused by the signature check while signing is on: unsigned, MAVLink 1 (which cannot
    /// be signed), another key or altered, replayed, more than a minute old.
    #[serde(flatten)]
    pub signature: Rejections,
    /// From a system id other than the ground station's (or, for commands and parameters,
    /// an operator's).
    pub wrong_sender: u64,
    /// Setpoints, commands and parameter messages addressed to another vehicle or component.
    pub not_for_us: u64,
    /// Setpoints with a wrong frame or non-finite values.
    pub bad_setpoint: u64,
    /// Setpoints older (time of validity) than the newest already used.
    pub stale: u64,
    /// Setpoints dated further ahead than the link allows (see `vehicle_sim::validity`).
    pub future: u64,
    /// Frames whose payload does not decode.
    pub undecodable: u64,
}

/// What an accepted frame asks of the vehicle.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// Track this setpoint.
    Setpoint(TargetSetpoint),
    /// Answer this TIMESYNC request (boxed: a message is large next to a setpoint).
    Timesync(Box<MavMessage>),
    /// The ground station's clock against the wall clock; `signed` when signing is on (the
    /// frame passed the signature check), so that it may be trusted.
    StationClock {
        /// The clock.
        clock: StationClock,
        /// Whether it came signed.
        signed: bool,
    },
    /// Carry out this COMMAND_LONG or COMMAND_INT and acknowledge it.
    Command(CommandRequest),
    /// The deprecated SET_MODE message (no acknowledgement exists for it).
    SetMode {
        /// Its base_mode flags.
        base_mode: u8,
        /// Its custom_mode.
        custom_mode: u32,
    },
    /// A parameter-protocol request.
    Param(Peer, ParamRequest),
    /// A SET_POSITION_TARGET_LOCAL_NED or _GLOBAL_INT for a stock autopilot profile
    /// ([`crate::stock`]), for this vehicle, from the ground station; it reads it itself.
    StockTarget(Box<MavMessage>),
    /// A MISSION_COUNT or MISSION_ITEM_INT for a stock autopilot profile, for this vehicle:
    /// an upload of the mission protocol ([`crate::stock_fence`]).
    Mission(Peer, Box<MavMessage>),
    /// REQUEST_DATA_STREAM (ArduPilot's older stream protocol).
    #[allow(deprecated)]
    DataStream {
        /// The stream group.
        stream: proto::dialect::MavDataStream,
        /// Rate [Hz].
        rate_hz: u16,
        /// Start (true) or stop.
        start: bool,
    },
    /// Nothing to do, but the frame is authentic and from the ground station (a heartbeat,
    /// say): its source may be answered.
    Nothing,
}

/// What a parameter message asks.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamRequest {
    /// PARAM_REQUEST_LIST: every value.
    List,
    /// PARAM_REQUEST_READ by index (when `index >= 0`) or else by name.
    Read {
        /// The name sent (ignored when `index >= 0`).
        name: String,
        /// The index sent, -1 for by name.
        index: i16,
    },
    /// PARAM_SET.
    Set {
        /// The name.
        name: String,
        /// The value.
        value: f32,
        /// The type the sender says the value has.
        kind: MavParamType,
    },
}

/// A param_id as text: up to the first NUL (all 16 bytes when there is none); not UTF-8
/// gives a name that matches nothing.
fn name_of(id: &[u8; 16]) -> String {
    let end = id.iter().position(|&b| b == 0).unwrap_or(id.len());
    std::str::from_utf8(&id[..end])
        .map(str::to_string)
        .unwrap_or_else(|_| "\u{fffd}".to_string())
}

impl ParamRequest {
    /// From PARAM_REQUEST_READ.
    pub fn read(d: &PARAM_REQUEST_READ_DATA) -> Self {
        ParamRequest::Read {
            name: name_of(&d.param_id),
            index: d.param_index,
        }
    }

    /// From PARAM_SET.
    pub fn set(d: &PARAM_SET_DATA) -> Self {
        ParamRequest::Set {
            name: name_of(&d.param_id),
            value: d.param_value,
            kind: d.param_type,
        }
    }
}

/// Who sent a frame: where answers are addressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Peer {
    /// Its system id.
    pub system: u8,
    /// Its component id.
    pub component: u8,
}

/// A COMMAND_LONG or COMMAND_INT, whatever its command id.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandRequest {
    /// Who sent it (the acknowledgement goes back there).
    pub from: Peer,
    /// The command id as sent.
    pub id: u16,
    /// The command, when the dialect knows the id.
    pub command: Option<MavCmd>,
    /// param1..param7 (COMMAND_INT: param1..4, then x, y as numbers, and z).
    pub params: [f32; 7],
}

/// Where a message is addressed: its target system and, where it names one, component.
type Target = Option<(u8, Option<u8>)>;

/// A COMMAND_LONG or COMMAND_INT the dialect knows, from `from` to `(system, component)`.
fn known_command(from: Peer, to: (u8, u8), command: MavCmd, params: [f32; 7]) -> (Target, Command) {
    let request = CommandRequest {
        from,
        id: command as u16,
        command: Some(command),
        params,
    };
    (Some((to.0, Some(to.1))), Command::Command(request))
}

/// Reads a COMMAND_LONG (76) or COMMAND_INT (75) payload field by field, so a command id the
/// dialect does not know (which makes the typed decoder fail) still gets its UNSUPPORTED.
/// Returns the command id, the target (system, component) and the seven parameters.
fn raw_command(msgid: u32, payload: &[u8]) -> Option<(u16, u8, u8, [f32; 7])> {
    // MAVLink 2 cuts trailing zero bytes: put them back.
    let mut p = [0u8; 35];
    let n = payload.len().min(p.len());
    p[..n].copy_from_slice(&payload[..n]);
    let f = |i: usize| f32::from_le_bytes([p[4 * i], p[4 * i + 1], p[4 * i + 2], p[4 * i + 3]]);
    let i = |i: usize| i32::from_le_bytes([p[4 * i], p[4 * i + 1], p[4 * i + 2], p[4 * i + 3]]);
    let params = match msgid {
        COMMAND_LONG_ID => [f(0), f(1), f(2), f(3), f(4), f(5), f(6)],
        COMMAND_INT_ID => [f(0), f(1), f(2), f(3), i(4) as f32, i(5) as f32, f(6)],
        _ => return None,
    };
    Some((u16::from_le_bytes([p[28], p[29]]), p[30], p[31], params))
}

/// The vehicle's receive filter.
#[derive(Debug, Clone)]
pub struct VehicleInbox {
    own_id: u8,
    gcs_id: u8,
    /// System ids besides the ground station's whose commands and parameter messages are
    /// obeyed.
    operators: Vec<u8>,
    verifier: Option<Verifier>,
    /// Drops so far.
    pub drops: DropCounters,
    /// Setpoints let through.
    pub setpoints: u64,
    /// A stock autopilot profile: position targets are handed on raw
    /// ([`Command::StockTarget`]), not decoded as our setpoints.
    pub stock: bool,
}

impl VehicleInbox {
    /// An inbox for vehicle `own_id` obeying ground station `gcs_id`; with a verifier, only
    /// correctly signed frames get past.
    pub fn new(own_id: u8, gcs_id: u8, verifier: Option<Verifier>) -> Self {
        Self {
            own_id,
            gcs_id,
            operators: Vec::new(),
            verifier,
            drops: DropCounters::default(),
            setpoints: 0,
            stock: false,
        }
    }

    /// Also obeys commands and parameter messages from these system ids (operators: MAVProxy,
    /// QGroundControl, a MAVSDK program); setpoints stay the ground station's alone.
    pub fn with_operators(mut self, operators: &[u8]) -> Self {
        self.operators = operators.to_vec();
        self
    }

    /// True for a target our own: our system id or broadcast, and (where the message names
    /// one) our component (1) or every component.
    fn for_us(&self, system: u8, component: Option<u8>) -> bool {
        (system == self.own_id || system == 0)
            && component.is_none_or(|c| c == proto::contract::VEHICLE_COMPONENT_ID || c == 0)
    }

    /// Filters one frame received at `now_unix_micros`: `Some` for an authentic frame from the
    /// ground station or an operator, `None` (and a count) for everything dropped.
    pub fn accept(&mut self, frame: &RawFrame, now_unix_micros: u64) -> Option<Command> {
        // The signature is checked first, but the frame's timestamp is recorded only once it
        // has passed every check below: a genuine frame for another vehicle, replayed here
        // before this vehicle's own (which arrive late by design), must not lock those out.
        let authentic = match &mut self.verifier {
            Some(v) => match v.verify(frame, now_unix_micros) {
                Ok(a) => Some(a),
                Err(reason) => {
                    self.drops.signature.record(reason);
                    return None;
                }
            },
            None => None,
        };
        let ground = frame.sysid() == self.gcs_id;
        if !ground && !self.operators.contains(&frame.sysid()) {
            self.drops.wrong_sender += 1;
            return None;
        }
        let from = Peer {
            system: frame.sysid(),
            component: frame.compid(),
        };
        let msg = match frame.decode() {
            Ok(msg) => msg,
            Err(_) => {
                // A command the dialect does not know still deserves its UNSUPPORTED.
                let Some((id, system, component, params)) =
                    raw_command(frame.msgid(), frame.payload())
                else {
                    self.drops.undecodable += 1;
                    return None;
                };
                if !self.for_us(system, Some(component)) {
                    self.drops.not_for_us += 1;
                    return None;
                }
                let request = CommandRequest {
                    from,
                    id,
                    command: None,
                    params,
                };
                self.commit(authentic);
                return Some(Command::Command(request));
            }
        };
        let (target, command) = match &msg {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(_) if !ground => {
                self.drops.wrong_sender += 1;
                return None;
            }
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(_) if !ground && self.stock => {
                self.drops.wrong_sender += 1;
                return None;
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
                target_system,
                ..
            })
            | MavMessage::SET_POSITION_TARGET_GLOBAL_INT(SET_POSITION_TARGET_GLOBAL_INT_DATA {
                target_system,
                ..
            }) if self.stock => {
                if *target_system != self.own_id {
                    self.drops.not_for_us += 1;
                    return None;
                }
                self.setpoints += 1;
                (None, Command::StockTarget(Box::new(msg.clone())))
            }
            #[allow(deprecated)]
            MavMessage::REQUEST_DATA_STREAM(d) => (
                Some((d.target_system, Some(d.target_component))),
                Command::DataStream {
                    stream: d.req_stream_id,
                    rate_hz: d.req_message_rate,
                    start: d.start_stop != 0,
                },
            ),
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(_) => match TargetSetpoint::decode(&msg) {
                Ok(sp) if sp.target_system == self.own_id => {
                    self.setpoints += 1;
                    (None, Command::Setpoint(sp))
                }
                Ok(_) => {
                    self.drops.not_for_us += 1;
                    return None;
                }
                Err(_) => {
                    self.drops.bad_setpoint += 1;
                    return None;
                }
            },
            MavMessage::TIMESYNC(_) => (None, Command::Timesync(Box::new(msg.clone()))),
            // Only the ground station's word on its own clock counts.
            MavMessage::SYSTEM_TIME(_) if !ground => (None, Command::Nothing),
            MavMessage::SYSTEM_TIME(_) => match StationClock::decode(&msg) {
                Ok(clock) => (
                    None,
                    Command::StationClock {
                        clock,
                        signed: authentic.is_some(),
                    },
                ),
                Err(_) => (None, Command::Nothing),
            },
            MavMessage::COMMAND_LONG(d) => known_command(
                from,
                (d.target_system, d.target_component),
                d.command,
                [
                    d.param1, d.param2, d.param3, d.param4, d.param5, d.param6, d.param7,
                ],
            ),
            MavMessage::COMMAND_INT(d) => known_command(
                from,
                (d.target_system, d.target_component),
                d.command,
                [
                    d.param1, d.param2, d.param3, d.param4, d.x as f32, d.y as f32, d.z,
                ],
            ),
            // Deprecated since 2015, but tools still send it.
            #[allow(deprecated)]
            MavMessage::SET_MODE(d) => (
                Some((d.target_system, None)),
                Command::SetMode {
                    base_mode: d.base_mode.bits(),
                    custom_mode: d.custom_mode,
                },
            ),
            MavMessage::MISSION_COUNT(d) if self.stock => (
                Some((d.target_system, Some(d.target_component))),
                Command::Mission(from, Box::new(msg.clone())),
            ),
            MavMessage::MISSION_ITEM_INT(d) if self.stock => (
                Some((d.target_system, Some(d.target_component))),
                Command::Mission(from, Box::new(msg.clone())),
            ),
            MavMessage::PARAM_REQUEST_LIST(d) => (
                Some((d.target_system, Some(d.target_component))),
                Command::Param(from, ParamRequest::List),
            ),
            MavMessage::PARAM_REQUEST_READ(d) => (
                Some((d.target_system, Some(d.target_component))),
                Command::Param(from, ParamRequest::read(d)),
            ),
            MavMessage::PARAM_SET(d) => (
                Some((d.target_system, Some(d.target_component))),
                Command::Param(from, ParamRequest::set(d)),
            ),
            _ => (None, Command::Nothing),
        };
        if let Some((system, component)) = target {
            if !self.for_us(system, component) {
                self.drops.not_for_us += 1;
                return None;
            }
        }
        self.commit(authentic);
        Some(command)
    }

    /// Records a frame's signature timestamp once it passed every check.
    fn commit(&mut self, authentic: Option<proto::signing::Authentic>) {
        if let (Some(v), Some(a)) = (&mut self.verifier, authentic) {
            v.commit(a);
        }
    }

    /// Refuses signed frames stamped before `unix_micros` (see [`Verifier::refuse_before`]).
    pub fn refuse_before(&mut self, unix_micros: u64) {
        if let Some(v) = &mut self.verifier {
            v.refuse_before(unix_micros);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use proto::frame::{encode_v2, FrameParser};
    use proto::signing::{Signer, SigningKey};

    fn setpoint(target: u8) -> MavMessage {
        TargetSetpoint {
            time_of_validity_ms: 5,
            target_system: target,
            position: [1.0, 2.0],
            velocity: [0.0, 0.0],
        }
        .encode()
    }

    fn frame(bytes: &[u8]) -> RawFrame {
        RawFrame::parse(bytes).expect("valid frame")
    }

    /// An unsigned setpoint for `target` from system `sysid`.
    fn unsigned(target: u8, sysid: u8, seq: u8) -> RawFrame {
        frame(&encode_v2(&setpoint(target), sysid, 190, seq))
    }

    const NOW: u64 = 1_800_000_000_000_000;

    #[test]
    fn obeys_only_its_ground_station_and_only_setpoints_for_itself() {
        let mut inbox = VehicleInbox::new(2, 255, None);
        assert!(matches!(
            inbox.accept(&unsigned(2, 255, 0), NOW),
            Some(Command::Setpoint(_))
        ));
        assert!(inbox.accept(&unsigned(2, 254, 0), NOW).is_none());
        assert!(inbox.accept(&unsigned(3, 255, 0), NOW).is_none());
        assert_eq!(
            (
                inbox.drops.wrong_sender,
                inbox.drops.not_for_us,
                inbox.setpoints
            ),
            (1, 1, 1)
        );
    }

    #[test]
    fn a_genuine_frame_for_another_vehicle_cannot_lock_this_one_out() {
        let key = SigningKey::from_passphrase("formation");
        let mut inbox = VehicleInbox::new(2, 255, Some(Verifier::new(key.clone(), false)));
        let mut gcs = Signer::new(key, 0);
        // The ground station signs follower 2's setpoint first; it is on its way (late)
        // when one for follower 3, signed later on the same stream, is replayed to 2.
        let own = gcs.encode_signed(&setpoint(2), 255, 190, 0, NOW);
        let other = gcs.encode_signed(&setpoint(3), 255, 190, 1, NOW + 20_000);
        assert!(inbox.accept(&frame(&other), NOW + 20_000).is_none());
        assert!(
            matches!(
                inbox.accept(&frame(&own), NOW + 400_000),
                Some(Command::Setpoint(_))
            ),
            "its own genuine setpoint is still taken"
        );
        assert_eq!(
            (inbox.drops.not_for_us, inbox.drops.signature.replay),
            (1, 0)
        );
    }

    #[test]
    fn frames_signed_before_the_vehicle_started_are_too_old() {
        let key = SigningKey::from_passphrase("formation");
        let mut inbox = VehicleInbox::new(2, 255, Some(Verifier::new(key.clone(), false)));
        inbox.refuse_before(NOW);
        let mut gcs = Signer::new(key, 0);
        let recorded = gcs.encode_signed(&setpoint(2), 255, 190, 0, NOW - 20_000_000);
        assert!(inbox.accept(&frame(&recorded), NOW).is_none());
        assert_eq!(inbox.drops.signature.too_old, 1);
        let fresh = gcs.encode_signed(&setpoint(2), 255, 190, 1, NOW + 10);
        assert!(inbox.accept(&frame(&fresh), NOW + 10).is_some());
    }

    #[test]
    fn with_signing_only_correctly_signed_fresh_frames_pass() {
        let key = SigningKey::from_passphrase("formation");
        let mut inbox = VehicleInbox::new(2, 255, Some(Verifier::new(key.clone(), false)));
        let mut signer = Signer::new(key, 0);
        let mut wrong = Signer::new(SigningKey::from_passphrase("attacker"), 0);
        let good = signer.encode_signed(&setpoint(2), 255, 190, 0, NOW);
        assert!(inbox.accept(&frame(&good), NOW).is_some());
        assert!(inbox.accept(&frame(&good), NOW).is_none(), "replay");
        assert!(
            inbox.accept(&unsigned(2, 255, 1), NOW).is_none(),
            "unsigned"
        );
        let forged = wrong.encode_signed(&setpoint(2), 255, 190, 2, NOW + 10);
        assert!(inbox.accept(&frame(&forged), NOW).is_none(), "wrong key");
        let d = inbox.drops;
        assert_eq!(
            (
                d.signature.replay,
                d.signature.unsigned,
                d.signature.bad_signature,
                inbox.setpoints
            ),
            (1, 1, 1, 1)
        );
    }

    proptest! {
        #[test]
        fn arbitrary_bytes_never_panic_and_never_obey_without_the_key(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            let key = SigningKey::from_passphrase("formation");
            let mut inbox = VehicleInbox::new(2, 255, Some(Verifier::new(key, false)));
            let mut parser = FrameParser::new();
            parser.push(&bytes);
            while let Some(f) = parser.next_frame() {
                prop_assert!(inbox.accept(&f, NOW).is_none());
            }
        }
    }
}
