//! What a vehicle lets in: every received frame passes here before it can move the robot.
//! A frame is obeyed only if it is authentic (signed with the shared key, when signing is on),
//! comes from the configured ground-station system id, is addressed to this vehicle and
//! decodes to a valid setpoint. Everything else is dropped and counted by reason, since the
//! MAVLink library would drop much of it silently.

use proto::contract::{StationClock, TargetSetpoint};
use proto::frame::RawFrame;
use proto::signing::{Rejections, Verifier};
use proto::MavMessage;
use serde::Serialize;

/// Frames dropped on receipt, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct DropCounters {
    /// Refused by the signature check while signing is on: unsigned, MAVLink 1 (which cannot
    /// be signed), another key or altered, replayed, more than a minute old.
    #[serde(flatten)]
    pub signature: Rejections,
    /// From a system id other than the ground station's.
    pub wrong_sender: u64,
    /// Setpoints addressed to another vehicle.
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
    /// Nothing to do, but the frame is authentic and from the ground station (a heartbeat,
    /// say): its source may be answered.
    Nothing,
}

/// The vehicle's receive filter.
#[derive(Debug, Clone)]
pub struct VehicleInbox {
    own_id: u8,
    gcs_id: u8,
    verifier: Option<Verifier>,
    /// Drops so far.
    pub drops: DropCounters,
    /// Setpoints let through.
    pub setpoints: u64,
}

impl VehicleInbox {
    /// An inbox for vehicle `own_id` obeying ground station `gcs_id`; with a verifier, only
    /// correctly signed frames get past.
    pub fn new(own_id: u8, gcs_id: u8, verifier: Option<Verifier>) -> Self {
        Self {
            own_id,
            gcs_id,
            verifier,
            drops: DropCounters::default(),
            setpoints: 0,
        }
    }

    /// Filters one frame received at `now_unix_micros`: `Some` for an authentic frame from the
    /// ground station, `None` (and a count) for everything dropped.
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
        if frame.sysid() != self.gcs_id {
            self.drops.wrong_sender += 1;
            return None;
        }
        let Ok(msg) = frame.decode() else {
            self.drops.undecodable += 1;
            return None;
        };
        let command = match &msg {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(_) => match TargetSetpoint::decode(&msg) {
                Ok(sp) if sp.target_system == self.own_id => {
                    self.setpoints += 1;
                    Command::Setpoint(sp)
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
            MavMessage::TIMESYNC(_) => Command::Timesync(Box::new(msg)),
            MavMessage::SYSTEM_TIME(_) => match StationClock::decode(&msg) {
                Ok(clock) => Command::StationClock {
                    clock,
                    signed: authentic.is_some(),
                },
                Err(_) => Command::Nothing,
            },
            _ => Command::Nothing,
        };
        if let (Some(v), Some(a)) = (&mut self.verifier, authentic) {
            v.commit(a);
        }
        Some(command)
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

    const NOW: u64 = 1_800_000_000_000_000;

    #[test]
    fn obeys_only_its_ground_station_and_only_setpoints_for_itself() {
        let mut inbox = VehicleInbox::new(2, 255, None);
        assert!(matches!(
            inbox.accept(&frame(&encode_v2(&setpoint(2), 255, 190, 0)), NOW),
            Some(Command::Setpoint(_))
        ));
        assert!(inbox
            .accept(&frame(&encode_v2(&setpoint(2), 254, 190, 0)), NOW)
            .is_none());
        assert!(inbox
            .accept(&frame(&encode_v2(&setpoint(3), 255, 190, 0)), NOW)
            .is_none());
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
            inbox
                .accept(&frame(&encode_v2(&setpoint(2), 255, 190, 1)), NOW)
                .is_none(),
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
