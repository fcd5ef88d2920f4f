//! One vehicle as it appears on the wire: the [`VehicleRuntime`] (plant, controller, setpoint
//! handling), its receive filter ([`VehicleInbox`]), its framer (one sequence counter and one
//! signing stream for everything it sends) and its heartbeat schedule. Pure: frames come in as
//! bytes already parsed, with the vehicle's local time and the wall-clock time passed in; the
//! frames to send come back as bytes. The `vehicle-sim` process and the ground station's
//! network world (`gcs::netsim`) drive the same node, so both run one vehicle code path.
//!
//! A setpoint is applied at its time of validity ([`crate::validity`]): an early one waits,
//! one dated too far ahead is refused. With signing, the ground station's signed SYSTEM_TIME
//! puts its clock on the vehicle's, and a clock that went back there is a ground station that
//! started again.
//!
//! Time: `now` is seconds on the vehicle's own clock (0 at its start), the clock of
//! `time_boot_ms` and of its TIMESYNC answers; `unix_micros` only stamps signatures.

use crate::inbox::{Command, DropCounters, VehicleInbox};
use crate::runtime::{RuntimeConfig, SetpointOutcome, VehicleRuntime};
use crate::streams::Streams;
use crate::validity::{Due, ValidityClock};
use crate::vehicle::{Vehicle, VehicleConfig};
use proto::contract::{
    timesync_reply, Heartbeat, VehicleMode, VehicleStatus, HEARTBEAT_RATE_HZ, VEHICLE_COMPONENT_ID,
};
use proto::contract::{StationClock, TargetSetpoint};
use proto::frame::RawFrame;
use proto::rover::{Home, Kinematics};
use proto::signing::{Framer, Signer, SigningKey, Verifier};

/// Who a vehicle is and whom it obeys.
#[derive(Debug, Clone)]
pub struct NodeConfig {
    /// Its MAVLink system id.
    pub system_id: u8,
    /// The only system id whose setpoints it obeys (the ground station's, default 255).
    pub gcs_system_id: u8,
    /// Signing key: when given, everything sent is signed and only correctly signed frames
    /// are obeyed.
    pub signing_key: Option<SigningKey>,
    /// Signing link id of its outgoing frames.
    pub link_id: u8,
    /// Timing of the runtime.
    pub runtime: RuntimeConfig,
    /// With signing: how far the ground station's wall clock may be from this vehicle's [s].
    /// Signed frames stamped earlier than the vehicle's start less this are refused as too
    /// old, so a restarted vehicle cannot be driven by frames recorded before it started; and
    /// the ground station's signed clock (SYSTEM_TIME) dates setpoints while it agrees with
    /// their arrivals within this (default 1).
    pub clock_skew: f64,
    /// Where its local origin is on Earth, for GLOBAL_POSITION_INT and HOME_POSITION (default
    /// [`Home::SITL`]).
    pub home: Home,
}

/// Default of [`NodeConfig::clock_skew`] [s].
pub const DEFAULT_CLOCK_SKEW: f64 = 1.0;

/// How far ahead of its arrival a setpoint may be due before it is refused as `future` [s].
pub const MAX_EARLY: f64 = 2.0;

/// Stale setpoints in a row, each newer than the one before, that show a ground station
/// whose clock started again: half a second of 50 Hz setpoints.
pub const RESTART_RUN: usize = 25;

/// A setpoint due within this of its arrival is taken at once: it is on time, give or take
/// the scheduling of one control step [s].
pub const ON_TIME: f64 = 0.001;

/// Early setpoints waiting to be due, at most; beyond, the one due last is dropped (counted
/// `future`).
pub const MAX_WAITING: usize = 256;

/// What one received frame did.
#[derive(Debug, Default)]
pub struct Received {
    /// True when the frame was authentic and from the ground station: only then may the
    /// caller answer where it came from, so a forged frame cannot redirect telemetry.
    pub authentic: bool,
    /// Frames to send back at once (a TIMESYNC answer).
    pub replies: Vec<Vec<u8>>,
}

/// The vehicle's wire-level core.
#[derive(Debug)]
pub struct VehicleNode {
    system_id: u8,
    runtime: VehicleRuntime,
    inbox: VehicleInbox,
    framer: Framer,
    next_heartbeat: f64,
    reported_mode: VehicleMode,
    /// The ground station's clock, to apply each setpoint at its time of validity.
    validity: ValidityClock,
    /// Early setpoints and when they are due (local time), in arrival order.
    waiting: Vec<(f64, TargetSetpoint)>,
    /// Setpoints that arrived early and waited.
    early: u64,
    /// Stale setpoints in a row, each newer than the one before, and the last one's time of
    /// validity: a ground station whose clock started again.
    stale_run: (usize, u32),
    /// Times the ground station's clock was seen to start again.
    gcs_restarts: u64,
    /// The ground station's clock in its last signed SYSTEM_TIME [ms].
    station_boot_ms: Option<u32>,
    /// What it publishes when.
    streams: Streams,
    /// Its local origin on Earth.
    home: Home,
}

impl VehicleNode {
    /// A vehicle at its initial state, holding there until a setpoint arrives, started at
    /// wall-clock time `boot_unix_micros`.
    pub fn new(vehicle: &VehicleConfig, cfg: &NodeConfig, boot_unix_micros: u64) -> Self {
        let signer = cfg.signing_key.clone().map(|k| Signer::new(k, cfg.link_id));
        // A frame may come up to MAX_EARLY before its time, so the genuine ones it overtook
        // (a link's reordering, or an attacker's early copy) may be that far behind it.
        let verifier = cfg.signing_key.clone().map(|k| {
            Verifier::new(k, false)
                .with_replay_window(std::time::Duration::from_secs_f64(MAX_EARLY))
        });
        let runtime = VehicleRuntime::new(vehicle, cfg.runtime);
        let mut inbox = VehicleInbox::new(cfg.system_id, cfg.gcs_system_id, verifier);
        let skew = (cfg.clock_skew.max(0.0) * 1e6).min(u64::MAX as f64) as u64;
        inbox.refuse_before(boot_unix_micros.saturating_sub(skew));
        Self {
            system_id: cfg.system_id,
            reported_mode: runtime.mode(),
            runtime,
            inbox,
            framer: Framer::new(cfg.system_id, VEHICLE_COMPONENT_ID, signer),
            next_heartbeat: 0.0,
            validity: ValidityClock::new(MAX_EARLY, cfg.clock_skew.max(0.0)),
            station_boot_ms: None,
            waiting: Vec::new(),
            early: 0,
            stale_run: (0, 0),
            gcs_restarts: 0,
            streams: Streams::new(cfg.runtime.step, cfg.runtime.telemetry_period),
            home: cfg.home,
        }
    }

    /// Its published streams, for the stream commands and the TELEM_RATE parameter.
    pub fn streams_mut(&mut self) -> &mut Streams {
        &mut self.streams
    }

    /// Its published streams.
    pub fn streams(&self) -> &Streams {
        &self.streams
    }

    /// Its system id.
    pub fn system_id(&self) -> u8 {
        self.system_id
    }

    /// Local time of its next step [s].
    pub fn time(&self) -> f64 {
        self.runtime.time()
    }

    /// Its current mode.
    pub fn mode(&self) -> VehicleMode {
        self.runtime.mode()
    }

    /// The robot.
    pub fn vehicle(&self) -> &Vehicle {
        self.runtime.vehicle()
    }

    /// Frames dropped on receipt so far, by reason (stale setpoints included).
    pub fn drops(&self) -> DropCounters {
        self.inbox.drops
    }

    /// Setpoints that passed the receive filter.
    pub fn setpoints(&self) -> u64 {
        self.inbox.setpoints
    }

    /// Setpoints that arrived before they were due and waited.
    pub fn early(&self) -> u64 {
        self.early
    }

    /// Takes one frame received at local time `now`: a setpoint becomes the target from the
    /// next step on, a TIMESYNC request is answered at once, everything not authentic from
    /// the ground station is dropped and counted.
    pub fn on_frame(&mut self, now: f64, frame: &RawFrame, unix_micros: u64) -> Received {
        let Some(command) = self.inbox.accept(frame, unix_micros) else {
            return Received::default();
        };
        let mut replies = Vec::new();
        match command {
            Command::Setpoint(sp) => match self.validity.due(now, sp.time_of_validity_ms) {
                Due::Future => self.inbox.drops.future += 1,
                Due::At(due) if due <= now + ON_TIME => self.apply(now, sp),
                Due::At(due) => {
                    self.early += 1;
                    if self.waiting.len() == MAX_WAITING {
                        self.inbox.drops.future += 1;
                    } else {
                        self.waiting.push((due, sp));
                    }
                }
            },
            Command::Timesync(msg) => {
                // One nanosecond past the boot instant, so an answer is never mistaken for a
                // request (tc1 = 0).
                let now_ns = (now * 1e9).round() as i64 + 1;
                if let Some(reply) = timesync_reply(&msg, now_ns) {
                    replies.push(self.framer.frame(&reply, unix_micros));
                }
            }
            Command::StationClock { clock, signed } => {
                // Only the ground station's signed word is trusted: unsigned, anyone could
                // move every setpoint's due time with one datagram.
                if signed {
                    self.on_station_clock(now, clock, unix_micros);
                }
            }
            Command::Nothing => {}
        }
        Received {
            authentic: true,
            replies,
        }
    }

    /// The ground station's signed clock, received at local time `now` and wall-clock
    /// `unix_micros`: the offset between its clock and this vehicle's, through the wall clock.
    /// A clock that went back is a ground station that started again: what was learnt of the
    /// old one is forgotten, so its first setpoints are taken at once.
    fn on_station_clock(&mut self, now: f64, clock: StationClock, unix_micros: u64) {
        if self
            .station_boot_ms
            .is_some_and(|last| clock.boot_ms < last)
        {
            self.new_station();
        }
        self.station_boot_ms = Some(clock.boot_ms);
        let wall_to_local = clock.boot_unix_micros() - unix_micros as i64;
        self.validity.trust(now + wall_to_local as f64 * 1e-6);
    }

    /// Forgets the ground station's clock and the setpoints waiting on it: it started again.
    fn new_station(&mut self) {
        self.gcs_restarts += 1;
        self.stale_run = (0, 0);
        self.waiting.clear();
        self.validity.forget();
        self.runtime.forget_validity();
    }

    /// Setpoints applied by the estimate from arrivals because the ground station's signed
    /// clock disagreed with it by more than the clock skew allowed.
    pub fn clock_mismatched(&self) -> u64 {
        self.validity.mismatched()
    }

    /// Times the ground station's clock was seen to start again (a restarted ground
    /// station), after which its setpoints were taken anew.
    pub fn gcs_restarts(&self) -> u64 {
        self.gcs_restarts
    }

    /// Hands a setpoint that is due to the runtime, counting it if it is stale. A run of
    /// [`RESTART_RUN`] stale setpoints in a row, each newer than the one before, is a ground
    /// station whose clock started again: its setpoints are then taken from this one on.
    fn apply(&mut self, at: f64, sp: TargetSetpoint) {
        if self.runtime.on_setpoint(at, sp) == SetpointOutcome::Accepted {
            self.stale_run = (0, 0);
            return;
        }
        let (run, last) = self.stale_run;
        let run = if run > 0 && sp.time_of_validity_ms <= last {
            1
        } else {
            run + 1
        };
        self.stale_run = (run, sp.time_of_validity_ms);
        if run < RESTART_RUN {
            self.inbox.drops.stale += 1;
            return;
        }
        self.gcs_restarts += 1;
        self.stale_run = (0, 0);
        self.runtime.forget_validity();
        let taken = self.runtime.on_setpoint(at, sp);
        debug_assert_eq!(taken, SetpointOutcome::Accepted);
    }

    /// Applies the waiting setpoints due by `t`, in the order they are due.
    fn release_due(&mut self, t: f64) {
        if self.waiting.is_empty() {
            return;
        }
        let (mut due, rest): (Vec<_>, Vec<_>) = self.waiting.drain(..).partition(|(d, _)| *d <= t);
        self.waiting = rest;
        due.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (at, sp) in due {
            self.apply(at, sp);
        }
    }

    /// Runs one internal step from [`VehicleNode::time`]: first what is due at its start
    /// (telemetry of the state there, so `time_boot_ms` matches the state; a heartbeat once a
    /// second and at once when the mode changes, so the ground station sees coasting and
    /// holding as they start; the other streams and requested messages, [`Streams`]), then
    /// the step. Appends the frames to send to `out`: the contract's four, the heartbeat, the
    /// rest.
    pub fn step(&mut self, unix_micros: u64, out: &mut Vec<Vec<u8>>) {
        self.release_due(self.runtime.time());
        let due = self.streams.due(self.runtime.time());
        let contract = if due.sample {
            Some(self.runtime.sample())
        } else if due.contract().contains(&true) {
            Some(self.runtime.peek())
        } else {
            None
        };
        if let Some(tel) = contract {
            for (msg, send) in tel.encode().into_iter().zip(due.contract()) {
                if send {
                    out.push(self.framer.frame(&msg, unix_micros));
                }
            }
        }
        if self.streams.take_heartbeat_request() {
            self.next_heartbeat = self.next_heartbeat.min(self.runtime.time());
        }
        let t = self.runtime.time();
        if t >= self.next_heartbeat || self.runtime.mode() != self.reported_mode {
            if t >= self.next_heartbeat {
                self.next_heartbeat += 1.0 / HEARTBEAT_RATE_HZ;
            }
            self.reported_mode = self.runtime.mode();
            out.push(self.framer.frame(
                &Heartbeat::Vehicle(VehicleStatus::formation(self.reported_mode)).encode(),
                unix_micros,
            ));
        }
        let kinematics = self.kinematics();
        for msg in due.rover_messages(&self.home, &kinematics, self.system_id) {
            out.push(self.framer.frame(&msg, unix_micros));
        }
        self.runtime.step();
    }

    /// The state a map needs, at [`VehicleNode::time`] (the hand point, as LOCAL_POSITION_NED).
    fn kinematics(&self) -> Kinematics {
        let z = self.runtime.vehicle().zeta();
        Kinematics {
            time_boot_ms: (self.runtime.time() * 1000.0).round() as u32,
            position: [z[0], z[1]],
            velocity: [z[2], z[3]],
            heading: self.runtime.vehicle().state().th,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::paper_robot;
    use proto::frame::{encode_v2, FrameParser};
    use proto::MavMessage;

    fn node() -> VehicleNode {
        VehicleNode::new(
            &paper_robot(1).unwrap(),
            &NodeConfig {
                system_id: 2,
                gcs_system_id: 255,
                signing_key: None,
                link_id: 0,
                runtime: RuntimeConfig::default(),
                clock_skew: DEFAULT_CLOCK_SKEW,
                home: Home::SITL,
            },
            0,
        )
    }

    fn decode(frames: &[Vec<u8>]) -> Vec<MavMessage> {
        frames
            .iter()
            .map(|b| RawFrame::parse(b).unwrap().decode().unwrap())
            .collect()
    }

    #[test]
    fn first_step_sends_telemetry_and_a_heartbeat_then_telemetry_every_20_ms() {
        let mut n = node();
        let mut out = Vec::new();
        n.step(0, &mut out);
        let msgs = decode(&out);
        assert_eq!(
            msgs.len(),
            9,
            "four telemetry messages, a heartbeat and, at step 0, every other stream"
        );
        assert!(matches!(msgs[4], MavMessage::HEARTBEAT(_)));
        assert!(matches!(msgs[5], MavMessage::GLOBAL_POSITION_INT(_)));
        out.clear();
        for _ in 0..19 {
            n.step(0, &mut out);
        }
        assert!(out.is_empty());
        n.step(0, &mut out);
        assert_eq!(out.len(), 4);
        // One sequence counter for everything sent.
        let seqs: Vec<u8> = out
            .iter()
            .map(|b| RawFrame::parse(b).unwrap().seq())
            .collect();
        assert_eq!(seqs, vec![9, 10, 11, 12]);
    }

    /// The contract's four messages, byte for byte, as the runtime's own 50 Hz schedule
    /// makes them (what the node sent before it had streams), and the map's messages at their
    /// rates, stamped with a contract sample's time_boot_ms.
    #[test]
    fn default_streams_keep_the_contract_bytes() {
        let mut n = node();
        let mut reference = VehicleRuntime::new(&paper_robot(1).unwrap(), RuntimeConfig::default());
        let sp = TargetSetpoint {
            time_of_validity_ms: 0,
            target_system: 2,
            position: [0.5, 1.5],
            velocity: [0.2, 0.0],
        };
        reference.on_setpoint(0.0, sp);
        n.apply(0.0, sp);
        let mut counts = std::collections::BTreeMap::<String, usize>::new();
        let mut contract_times = Vec::new();
        let mut out = Vec::new();
        for _ in 0..2000 {
            out.clear();
            n.step(0, &mut out);
            let want: Vec<MavMessage> = reference
                .telemetry()
                .map(|t| t.encode())
                .unwrap_or_default();
            reference.step();
            let msgs = decode(&out);
            let contract: Vec<MavMessage> = msgs
                .iter()
                .filter(|m| {
                    matches!(
                        m,
                        MavMessage::LOCAL_POSITION_NED(_)
                            | MavMessage::ATTITUDE(_)
                            | MavMessage::POSITION_TARGET_LOCAL_NED(_)
                            | MavMessage::DEBUG_VECT(_)
                    )
                })
                .cloned()
                .collect();
            assert_eq!(contract, want, "at {} s", n.time());
            if let Some(MavMessage::LOCAL_POSITION_NED(d)) = want.first() {
                contract_times.push(d.time_boot_ms);
            }
            for m in &msgs {
                let name = format!("{m:?}");
                *counts
                    .entry(name.split('(').next().unwrap().to_string())
                    .or_default() += 1;
                if let MavMessage::GLOBAL_POSITION_INT(d) = m {
                    assert!(contract_times.last() == Some(&d.time_boot_ms), "{d:?}");
                }
            }
        }
        // Heartbeats (1 Hz and at every mode change) are not a stream.
        let counts: Vec<(&str, usize)> = counts
            .iter()
            .filter(|(k, _)| k.as_str() != "HEARTBEAT")
            .map(|(k, v)| (k.as_str(), *v))
            .collect();
        assert_eq!(
            counts,
            [
                ("ATTITUDE", 100),
                ("DEBUG_VECT", 100),
                ("GLOBAL_POSITION_INT", 20),
                ("GPS_RAW_INT", 10),
                ("LOCAL_POSITION_NED", 100),
                ("POSITION_TARGET_LOCAL_NED", 100),
                ("SYS_STATUS", 2),
                ("VFR_HUD", 8),
            ]
        );
    }

    #[test]
    fn setpoints_and_timesync_from_the_ground_station_only() {
        let mut n = node();
        let sp = TargetSetpoint {
            time_of_validity_ms: 10,
            target_system: 2,
            position: [0.0, 1.0],
            velocity: [0.0, 0.0],
        }
        .encode();
        let frame = |m: &MavMessage, sysid: u8| {
            let mut p = FrameParser::new();
            p.push(&encode_v2(m, sysid, 190, 0));
            p.next_frame().unwrap()
        };
        assert!(n.on_frame(0.0, &frame(&sp, 255), 0).authentic);
        assert!(!n.on_frame(0.0, &frame(&sp, 254), 0).authentic);
        assert_eq!((n.setpoints(), n.drops().wrong_sender), (1, 1));
        let reply = n.on_frame(0.5, &frame(&proto::contract::timesync_request(7), 255), 0);
        match &decode(&reply.replies)[..] {
            [MavMessage::TIMESYNC(d)] => assert_eq!((d.tc1, d.ts1), (500_000_001, 7)),
            other => panic!("expected one TIMESYNC answer, got {other:?}"),
        }
    }
}
