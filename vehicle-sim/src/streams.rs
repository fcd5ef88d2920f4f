//! The vehicle's published streams: which message goes out at which control step, and the
//! MAVLink commands that change that (MAV_CMD_SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL,
//! REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES), as mavlink.io's message-interval protocol
//! and ArduPilot answer them. Pure: [`crate::node::VehicleNode::step`] asks [`Streams::due`]
//! at each step what to send and encodes it (`proto::contract`, `proto::rover`); the command
//! dispatcher (`crate::commands`) hands stream commands to [`Streams::command`] and sends the
//! COMMAND_ACK and the replies it returns.
//!
//! Every stream has an interval on the control-step grid (1 ms by default) and goes out at the
//! steps whose index is a multiple of it, so streams with commensurate intervals share their
//! `time_boot_ms`: the ground station assembles the four contract messages by equal
//! `time_boot_ms`, and a map's GLOBAL_POSITION_INT at 10 Hz is stamped with the same instant
//! as every fifth LOCAL_POSITION_NED.
//!
//! The four contract messages (LOCAL_POSITION_NED, ATTITUDE, POSITION_TARGET_LOCAL_NED,
//! DEBUG_VECT) are one sample with one interval: setting any of them sets the four, since the
//! ground station needs all four of a sample and Omega is averaged over the sample's period
//! (`crate::runtime`). TELEM_RATE is that interval as a rate.

use proto::contract::{HEARTBEAT_RATE_HZ, TELEMETRY_MESSAGES};
use proto::dialect::{MavCmd, MavResult, MavSeverity};
use proto::dialect::{HEARTBEAT_DATA, MESSAGE_INTERVAL_DATA};
use proto::rover::{self, Home, Kinematics};
use proto::MavMessage;
use proto::MessageData;

/// A message the vehicle publishes on its schedule (the heartbeat aside: its 1 Hz and its
/// announcements of mode changes are the heartbeat protocol's, `crate::node`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Published {
    /// LOCAL_POSITION_NED (32), contract.
    LocalPositionNed,
    /// ATTITUDE (30), contract.
    Attitude,
    /// POSITION_TARGET_LOCAL_NED (85), contract.
    PositionTargetLocalNed,
    /// DEBUG_VECT (250) "sta_s", contract.
    DebugVect,
    /// GLOBAL_POSITION_INT (33).
    GlobalPositionInt,
    /// GPS_RAW_INT (24).
    GpsRawInt,
    /// VFR_HUD (74).
    VfrHud,
    /// SYS_STATUS (1).
    SysStatus,
    /// HOME_POSITION (242), on request by default.
    HomePosition,
    /// AUTOPILOT_VERSION (148), on request by default.
    AutopilotVersion,
}

/// Every published message, contract first in [`TELEMETRY_MESSAGES`] order.
pub const PUBLISHED: [Published; 10] = [
    Published::LocalPositionNed,
    Published::Attitude,
    Published::PositionTargetLocalNed,
    Published::DebugVect,
    Published::GlobalPositionInt,
    Published::GpsRawInt,
    Published::VfrHud,
    Published::SysStatus,
    Published::HomePosition,
    Published::AutopilotVersion,
];

/// MAVLink message id of HEARTBEAT.
pub const HEARTBEAT_ID: u32 = HEARTBEAT_DATA::ID;
/// MAVLink message id of MESSAGE_INTERVAL.
pub const MESSAGE_INTERVAL_ID: u32 = MESSAGE_INTERVAL_DATA::ID;

impl Published {
    /// Its MAVLink message id.
    pub fn id(self) -> u32 {
        match self {
            Published::LocalPositionNed => 32,
            Published::Attitude => 30,
            Published::PositionTargetLocalNed => 85,
            Published::DebugVect => 250,
            Published::GlobalPositionInt => 33,
            Published::GpsRawInt => 24,
            Published::VfrHud => 74,
            Published::SysStatus => 1,
            Published::HomePosition => 242,
            Published::AutopilotVersion => 148,
        }
    }

    /// The published message with MAVLink id `id`.
    pub fn from_id(id: u32) -> Option<Self> {
        PUBLISHED.into_iter().find(|p| p.id() == id)
    }

    fn index(self) -> usize {
        PUBLISHED.iter().position(|p| *p == self).expect("listed")
    }

    /// Its slot in the schedule: the contract messages share slot 0.
    fn slot(self) -> usize {
        self.index().saturating_sub(3)
    }

    /// Default interval [µs], None when sent on request only. The contract's is the runtime's
    /// telemetry period (`--telemetry-rate`, 50 Hz), given to [`Streams::new`].
    fn default_interval_us(self) -> Option<f64> {
        match self {
            Published::GlobalPositionInt => Some(100_000.0),
            Published::GpsRawInt => Some(200_000.0),
            Published::VfrHud => Some(250_000.0),
            Published::SysStatus => Some(1_000_000.0),
            Published::HomePosition | Published::AutopilotVersion => None,
            _ => unreachable!("the contract's default comes from the runtime"),
        }
    }
}

/// Schedule slots: the contract sample, then one per other published message.
const SLOTS: usize = PUBLISHED.len() - 3;

/// Longest interval a stream can be set to [µs]; longer requests get this (as ArduPilot does).
pub const MAX_INTERVAL_US: f64 = 60e6;

/// The shortest interval a stream may be given [µs]: 100 Hz, twice the contract's default
/// rate. A shorter one is DENIED "too fast" (with a STATUSTEXT saying so), as ArduPilot denies
/// what its scheduler cannot bear; TELEM_RATE has the same ceiling. What a tool can make the
/// vehicle send is so bounded: its ten streams at most 100 Hz each.
pub const MIN_INTERVAL_US: f64 = 10_000.0;

/// What to send at one step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Due {
    /// The contract sample is due on its schedule: take it with
    /// `VehicleRuntime::sample` (Omega's average starts again).
    pub sample: bool,
    /// Per [`PUBLISHED`] message, whether it goes out now (on its schedule or requested). A
    /// contract message requested off-schedule is sent from `VehicleRuntime::peek`, which leaves
    /// Omega's average running.
    pub messages: [bool; PUBLISHED.len()],
}

impl Due {
    /// Whether `message` goes out now.
    pub fn has(&self, message: Published) -> bool {
        self.messages[message.index()]
    }

    /// Which of the four contract messages go out now, in [`TELEMETRY_MESSAGES`] order.
    pub fn contract(&self) -> [bool; 4] {
        std::array::from_fn(|i| self.messages[i])
    }

    /// The non-contract messages due now, encoded from the vehicle's state `k` about `home`,
    /// in [`PUBLISHED`] order.
    pub fn rover_messages(&self, home: &Home, k: &Kinematics, system_id: u8) -> Vec<MavMessage> {
        PUBLISHED[4..]
            .iter()
            .filter(|p| self.has(**p))
            .map(|p| match p {
                Published::GlobalPositionInt => rover::global_position_int(home, k),
                Published::GpsRawInt => rover::gps_raw_int(home, k),
                Published::VfrHud => rover::vfr_hud(home, k),
                Published::SysStatus => rover::sys_status(),
                Published::HomePosition => rover::home_position(home, k.time_boot_ms as u64 * 1000),
                Published::AutopilotVersion => rover::autopilot_version(system_id),
                _ => unreachable!("contract messages come from the runtime"),
            })
            .collect()
    }
}

/// The schedule of everything the vehicle publishes, and its one-off requests.
#[derive(Debug, Clone)]
pub struct Streams {
    /// The control step [s]: the grid of every interval.
    step: f64,
    /// Interval per slot [steps], None when off.
    intervals: [Option<u32>; SLOTS],
    /// The defaults, restored by an interval of 0.
    defaults: [Option<u32>; SLOTS],
    /// Messages requested once (MAV_CMD_REQUEST_MESSAGE), sent at the next step.
    requested: [bool; PUBLISHED.len()],
    /// A HEARTBEAT was requested once.
    heartbeat_requested: bool,
}

impl Streams {
    /// The default schedule for control step `step` [s] and contract telemetry period
    /// `telemetry_period` [s] (each rounded to the step grid, at least one step).
    pub fn new(step: f64, telemetry_period: f64) -> Self {
        let mut s = Self {
            step,
            intervals: [None; SLOTS],
            defaults: [None; SLOTS],
            requested: [false; PUBLISHED.len()],
            heartbeat_requested: false,
        };
        s.defaults[0] = Some(s.steps(telemetry_period * 1e6));
        for p in &PUBLISHED[4..] {
            s.defaults[p.slot()] = p.default_interval_us().map(|us| s.steps(us));
        }
        s.intervals = s.defaults;
        s
    }

    /// An interval [µs] on the step grid: rounded to the nearest step, at least one step (a
    /// shorter interval gets one step, as ArduPilot gives 1 ms), at most [`MAX_INTERVAL_US`].
    fn steps(&self, interval_us: f64) -> u32 {
        let max = (MAX_INTERVAL_US * 1e-6 / self.step).floor().max(1.0);
        (interval_us * 1e-6 / self.step).round().clamp(1.0, max) as u32
    }

    /// The interval of `message` [µs], None when off.
    pub fn interval_us(&self, message: Published) -> Option<f64> {
        self.intervals[message.slot()].map(|n| n as f64 * self.step * 1e6)
    }

    /// What goes out at the step starting at local time `t` [s]: the streams whose interval
    /// divides the step's index, and the messages requested since the previous step (each
    /// once).
    pub fn due(&mut self, t: f64) -> Due {
        let k = (t / self.step).round() as u64;
        let mut due = Due::default();
        let on_schedule =
            |slot: usize| matches!(self.intervals[slot], Some(n) if k.is_multiple_of(n as u64));
        due.sample = on_schedule(0);
        for (i, p) in PUBLISHED.iter().enumerate() {
            due.messages[i] = on_schedule(p.slot()) || self.requested[i];
        }
        self.requested = [false; PUBLISHED.len()];
        due
    }

    /// Takes a pending one-off HEARTBEAT request (MAV_CMD_REQUEST_MESSAGE 0): the node then
    /// sends its heartbeat at once.
    pub fn take_heartbeat_request(&mut self) -> bool {
        std::mem::take(&mut self.heartbeat_requested)
    }

    /// Handles a stream command with its seven parameters (COMMAND_LONG's, or COMMAND_INT's
    /// as floats). None when `command` is not a stream command; otherwise its result and the
    /// messages to send right after the COMMAND_ACK (MESSAGE_INTERVAL, as mavlink.io's
    /// GET_MESSAGE_INTERVAL says: ACK, then the answer). Requested messages are not returned:
    /// they go out at the next step, with that step's state and `time_boot_ms`.
    ///
    /// Results (docs/protocol.md, "Streams"):
    /// - SET_MESSAGE_INTERVAL (511): param1 message id, param2 interval [µs] (> 0; 0 the
    ///   default; -1 off). ACCEPTED for a published message (longer than 60 s get 60 s,
    ///   others the nearest step: GET tells what was set); DENIED for an interval under
    ///   [`MIN_INTERVAL_US`] (10 ms, with a STATUSTEXT "too fast"), an id the vehicle does not
    ///   publish, an interval below -1, NaN or infinite parameters, and for HEARTBEAT other
    ///   than its default (1 Hz, fixed).
    /// - GET_MESSAGE_INTERVAL (510): ACCEPTED and MESSAGE_INTERVAL with the interval [µs], -1
    ///   when off, 0 for a message the vehicle does not publish; DENIED for a bad id.
    /// - REQUEST_MESSAGE (512): param1 a published message, HEARTBEAT, HOME_POSITION or
    ///   AUTOPILOT_VERSION: ACCEPTED, sent once at the next step; MESSAGE_INTERVAL with param2
    ///   a message id: as GET_MESSAGE_INTERVAL; anything else DENIED.
    /// - REQUEST_AUTOPILOT_CAPABILITIES (520): param1 1: ACCEPTED, AUTOPILOT_VERSION at the
    ///   next step; 0: ACCEPTED, nothing; anything else DENIED.
    ///
    /// param7 (response target) is not used: the vehicle answers where it answers everything.
    #[allow(deprecated)] // GET_MESSAGE_INTERVAL and REQUEST_AUTOPILOT_CAPABILITIES: tools send them
    pub fn command(
        &mut self,
        command: MavCmd,
        params: [f32; 7],
    ) -> Option<(MavResult, Vec<MavMessage>)> {
        let denied = Some((MavResult::MAV_RESULT_DENIED, Vec::new()));
        let accepted = |replies| Some((MavResult::MAV_RESULT_ACCEPTED, replies));
        match command {
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let (Some(id), Some(us)) = (message_id(params[0]), whole(params[1])) else {
                    return denied;
                };
                if id == HEARTBEAT_ID {
                    return if us == 0.0 || us == 1e6 / HEARTBEAT_RATE_HZ {
                        accepted(Vec::new())
                    } else {
                        denied
                    };
                }
                let Some(p) = Published::from_id(id) else {
                    return denied;
                };
                let slot = p.slot();
                self.intervals[slot] = match us {
                    -1.0 => None,
                    0.0 => self.defaults[slot],
                    us if us >= MIN_INTERVAL_US => Some(self.steps(us)),
                    us if us > 0.0 => {
                        let text = format!("Requested rate for message ID {id} too fast");
                        let said = rover::statustext(MavSeverity::MAV_SEVERITY_WARNING, &text, 0);
                        return Some((MavResult::MAV_RESULT_DENIED, said));
                    }
                    _ => return denied,
                };
                accepted(Vec::new())
            }
            MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL => match message_id(params[0]) {
                Some(id) => accepted(vec![self.message_interval(id)]),
                None => denied,
            },
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let Some(id) = message_id(params[0]) else {
                    return denied;
                };
                if id == MESSAGE_INTERVAL_ID {
                    return match message_id(params[1]) {
                        Some(of) => accepted(vec![self.message_interval(of)]),
                        None => denied,
                    };
                }
                if id == HEARTBEAT_ID {
                    self.heartbeat_requested = true;
                    return accepted(Vec::new());
                }
                match Published::from_id(id) {
                    Some(p) => {
                        self.requested[p.index()] = true;
                        accepted(Vec::new())
                    }
                    None => denied,
                }
            }
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => match params[0] {
                1.0 => {
                    self.requested[Published::AutopilotVersion.index()] = true;
                    accepted(Vec::new())
                }
                0.0 => accepted(Vec::new()),
                _ => denied,
            },
            _ => None,
        }
    }

    /// MESSAGE_INTERVAL for message id `id`: its interval [µs], -1 when off, 0 when the vehicle
    /// does not publish it.
    fn message_interval(&self, id: u32) -> MavMessage {
        let us = if id == HEARTBEAT_ID {
            Some(1e6 / HEARTBEAT_RATE_HZ)
        } else {
            match Published::from_id(id) {
                Some(p) => self.interval_us(p),
                None => return rover::message_interval(id, 0),
            }
        };
        rover::message_interval(id, us.map_or(-1, |us| us.round() as i32))
    }

    /// Sets the contract sample's rate [Hz] (the TELEM_RATE parameter), rounded to the step
    /// grid (30 Hz gives 33 ms, 30.3 Hz). Refused unless finite and in
    /// [`Streams::telemetry_rate_range`].
    #[allow(clippy::result_unit_err)]
    pub fn set_telemetry_rate(&mut self, hz: f64) -> Result<(), ()> {
        let (lo, hi) = self.telemetry_rate_range();
        // A hair of tolerance, so the bounds themselves (1000 Hz = 1 ms) are accepted.
        if !(hz.is_finite() && hz >= lo * (1.0 - 1e-9) && hz <= hi * (1.0 + 1e-9)) {
            return Err(());
        }
        self.intervals[0] = Some(self.steps(1e6 / hz));
        Ok(())
    }

    /// The contract sample's rate [Hz] as scheduled (on the step grid), 0 when off.
    pub fn telemetry_rate(&self) -> f64 {
        self.intervals[0].map_or(0.0, |n| 1.0 / (n as f64 * self.step))
    }

    /// Rates [`Streams::set_telemetry_rate`] takes [Hz]: one sample a minute to one per
    /// [`MIN_INTERVAL_US`] (or per step, on a coarser step).
    pub fn telemetry_rate_range(&self) -> (f64, f64) {
        (
            1e6 / MAX_INTERVAL_US,
            (1.0 / self.step).min(1e6 / MIN_INTERVAL_US),
        )
    }
}

/// A whole number carried in a float parameter, None when NaN or infinite. Integers up to
/// 2^24 are exact in f32; others are rounded.
fn whole(v: f32) -> Option<f64> {
    v.is_finite().then(|| (v as f64).round())
}

/// A message id parameter: a whole number in 0..=16777215 (MAVLink 2's 24-bit ids).
fn message_id(v: f32) -> Option<u32> {
    whole(v)
        .filter(|id| (0.0..=16_777_215.0).contains(id))
        .map(|id| id as u32)
}

// The contract messages in PUBLISHED are TELEMETRY_MESSAGES, in that order.
const _: () = assert!(TELEMETRY_MESSAGES.len() == 4);

#[cfg(test)]
#[allow(deprecated)]
mod tests {
    use super::*;

    fn streams() -> Streams {
        Streams::new(0.001, 0.02)
    }

    /// Steps 0..n from t = 0 in 1 ms steps; per published message, the step indices at which
    /// it went out.
    fn run(s: &mut Streams, n: u64) -> Vec<Vec<u64>> {
        let mut at = vec![Vec::new(); PUBLISHED.len()];
        for k in 0..n {
            let due = s.due(k as f64 * 0.001);
            for (i, sent) in due.messages.iter().enumerate() {
                if *sent {
                    at[i].push(k);
                }
            }
            assert_eq!(due.sample, due.contract() == [true; 4], "step {k}");
        }
        at
    }

    fn set(s: &mut Streams, id: u32, us: f32) -> MavResult {
        let (r, replies) = s
            .command(
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [id as f32, us, 0.0, 0.0, 0.0, 0.0, 0.0],
            )
            .unwrap();
        // Only a "too fast" refusal says why, in a STATUSTEXT.
        assert!(
            replies.is_empty()
                || (r == MavResult::MAV_RESULT_DENIED
                    && matches!(&replies[..], [MavMessage::STATUSTEXT(_)])),
            "{replies:?}"
        );
        r
    }

    fn get(s: &mut Streams, id: f32) -> (MavResult, Option<(u16, i32)>) {
        let (r, replies) = s
            .command(
                MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL,
                [id, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            )
            .unwrap();
        let reply = match &replies[..] {
            [] => None,
            [MavMessage::MESSAGE_INTERVAL(d)] => Some((d.message_id, d.interval_us)),
            other => panic!("{other:?}"),
        };
        (r, reply)
    }

    fn request(s: &mut Streams, id: f32) -> MavResult {
        let (r, replies) = s
            .command(
                MavCmd::MAV_CMD_REQUEST_MESSAGE,
                [id, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            )
            .unwrap();
        assert!(replies.is_empty());
        r
    }

    const ACCEPTED: MavResult = MavResult::MAV_RESULT_ACCEPTED;
    const DENIED: MavResult = MavResult::MAV_RESULT_DENIED;

    #[test]
    fn default_rates_on_the_millisecond_grid() {
        let mut s = streams();
        let at = run(&mut s, 2000);
        for i in 0..4 {
            assert_eq!(at[i].len(), 100, "{:?} at 50 Hz", PUBLISHED[i]);
            assert!(at[i].iter().all(|k| k % 20 == 0));
        }
        let counts: Vec<usize> = at[4..].iter().map(Vec::len).collect();
        // 10 Hz, 5 Hz, 4 Hz, 1 Hz, on request, on request.
        assert_eq!(counts, vec![20, 10, 8, 2, 0, 0]);
        // Commensurate intervals share their steps, so their time_boot_ms: every
        // GLOBAL_POSITION_INT goes with a contract sample.
        assert!(at[4].iter().all(|k| at[0].contains(k)));
        assert_eq!(at[7], vec![0, 1000]);
        assert_eq!(s.telemetry_rate(), 50.0);
    }

    #[test]
    fn set_and_get_intervals() {
        let mut s = streams();
        assert_eq!(get(&mut s, 33.0), (ACCEPTED, Some((33, 100_000))));
        assert_eq!(set(&mut s, 33, 50_000.0), ACCEPTED);
        assert_eq!(get(&mut s, 33.0), (ACCEPTED, Some((33, 50_000))));
        assert_eq!(run(&mut s, 1000)[4].len(), 20);
        // Off, then back to the default.
        assert_eq!(set(&mut s, 33, -1.0), ACCEPTED);
        assert_eq!(get(&mut s, 33.0), (ACCEPTED, Some((33, -1))));
        assert!(run(&mut s, 1000)[4].is_empty());
        assert_eq!(set(&mut s, 33, 0.0), ACCEPTED);
        assert_eq!(get(&mut s, 33.0), (ACCEPTED, Some((33, 100_000))));
        // On-request messages can be streamed too.
        assert_eq!(get(&mut s, 242.0), (ACCEPTED, Some((242, -1))));
        assert_eq!(set(&mut s, 242, 1e6), ACCEPTED);
        assert_eq!(run(&mut s, 2000)[8], vec![0, 1000]);
    }

    #[test]
    fn intervals_snap_to_the_step_grid() {
        let mut s = streams();
        // Faster than 100 Hz: DENIED, and the stream keeps its interval.
        assert_eq!(set(&mut s, 24, 10_000.0), ACCEPTED);
        assert_eq!(run(&mut s, 50)[5].len(), 5);
        for us in [1.0, 10.0, 9_999.0] {
            assert_eq!(set(&mut s, 24, us), DENIED, "{us} us");
        }
        let (_, said) = s
            .command(
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [33.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            )
            .unwrap();
        match &said[..] {
            [MavMessage::STATUSTEXT(d)] => assert_eq!(
                d.text.to_str().unwrap(),
                "Requested rate for message ID 33 too fast"
            ),
            other => panic!("{other:?}"),
        }
        assert_eq!(get(&mut s, 24.0), (ACCEPTED, Some((24, 10_000))));
        // 30 Hz is 33 ms.
        assert_eq!(set(&mut s, 24, 33_333.0), ACCEPTED);
        assert_eq!(get(&mut s, 24.0), (ACCEPTED, Some((24, 33_000))));
        // Longer than a minute: a minute.
        assert_eq!(set(&mut s, 24, 1e9), ACCEPTED);
        assert_eq!(get(&mut s, 24.0), (ACCEPTED, Some((24, 60_000_000))));
        // A coarser control step is the grid.
        let mut coarse = Streams::new(0.004, 0.02);
        assert_eq!(set(&mut coarse, 74, 13_000.0), ACCEPTED);
        assert_eq!(get(&mut coarse, 74.0), (ACCEPTED, Some((74, 12_000))));
        assert_eq!(get(&mut coarse, 1.0), (ACCEPTED, Some((1, 1_000_000))));
    }

    #[test]
    fn the_contract_is_one_sample() {
        let mut s = streams();
        // Setting ATTITUDE sets the four.
        assert_eq!(set(&mut s, 30, 100_000.0), ACCEPTED);
        for id in [32.0, 30.0, 85.0, 250.0] {
            assert_eq!(get(&mut s, id).1.unwrap().1, 100_000);
        }
        assert_eq!(s.telemetry_rate(), 10.0);
        let at = run(&mut s, 1000);
        assert!(at[..4].iter().all(|a| a.len() == 10 && *a == at[0]));
        // 0 restores the runtime's period.
        assert_eq!(set(&mut s, 85, 0.0), ACCEPTED);
        assert_eq!(s.telemetry_rate(), 50.0);
    }

    #[test]
    fn bad_commands_are_denied() {
        let mut s = streams();
        let before = s.clone().intervals;
        // Not published: DENIED (the command is supported; its parameter is not).
        assert_eq!(set(&mut s, 147, 1e6), DENIED);
        assert_eq!(get(&mut s, 147.0), (ACCEPTED, Some((147, 0))));
        assert_eq!(request(&mut s, 147.0), DENIED);
        for bad in [f32::NAN, f32::INFINITY, -1.0, 2e7] {
            let (r, _) = s
                .command(
                    MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                    [bad, 1e5, 0.0, 0.0, 0.0, 0.0, 0.0],
                )
                .unwrap();
            assert_eq!(r, DENIED, "id {bad}");
            assert_eq!(get(&mut s, bad), (DENIED, None), "id {bad}");
            assert_eq!(request(&mut s, bad), DENIED, "id {bad}");
        }
        for bad in [f32::NAN, f32::NEG_INFINITY, -2.0, -1000.0] {
            assert_eq!(set(&mut s, 33, bad), DENIED, "interval {bad}");
        }
        // The heartbeat stays at 1 Hz.
        assert_eq!(set(&mut s, 0, 1e6), ACCEPTED);
        assert_eq!(set(&mut s, 0, 2e6), DENIED);
        assert_eq!(set(&mut s, 0, -1.0), DENIED);
        assert_eq!(get(&mut s, 0.0), (ACCEPTED, Some((0, 1_000_000))));
        for bad in [f32::NAN, 2.0, -1.0] {
            let r = s.command(
                MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                [bad, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            );
            assert_eq!(r.unwrap().0, DENIED, "param1 {bad}");
        }
        assert_eq!(s.intervals, before, "nothing denied changed the schedule");
        assert_eq!(run(&mut s, 1)[9], Vec::<u64>::new());
        // Not a stream command: the dispatcher's to answer.
        assert!(s
            .command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0; 7])
            .is_none());
    }

    #[test]
    fn requested_messages_go_out_once_at_the_next_step() {
        let mut s = streams();
        run(&mut s, 5);
        assert_eq!(request(&mut s, 242.0), ACCEPTED);
        assert_eq!(request(&mut s, 148.0), ACCEPTED);
        assert_eq!(request(&mut s, 30.0), ACCEPTED);
        let due = s.due(0.005);
        assert!(due.has(Published::HomePosition) && due.has(Published::AutopilotVersion));
        // A contract message off its schedule: alone, and not a sample (Omega's average runs
        // on).
        assert_eq!(due.contract(), [false, true, false, false]);
        assert!(!due.sample);
        assert_eq!(s.due(0.006), Due::default());
        let r = s.command(
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        assert_eq!(r, Some((ACCEPTED, Vec::new())));
        assert!(s.due(0.007).has(Published::AutopilotVersion));
        // HEARTBEAT is the node's: a flag it takes.
        assert!(!s.take_heartbeat_request());
        assert_eq!(request(&mut s, 0.0), ACCEPTED);
        assert!(s.take_heartbeat_request());
        assert!(!s.take_heartbeat_request());
        // MESSAGE_INTERVAL by REQUEST_MESSAGE: param2 is the message asked about.
        let (r, replies) = s
            .command(
                MavCmd::MAV_CMD_REQUEST_MESSAGE,
                [244.0, 74.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            )
            .unwrap();
        assert_eq!(r, ACCEPTED);
        assert!(matches!(&replies[..], [MavMessage::MESSAGE_INTERVAL(d)]
            if d.message_id == 74 && d.interval_us == 250_000));
    }

    #[test]
    fn telemetry_rate_parameter() {
        let mut s = streams();
        assert_eq!(s.set_telemetry_rate(25.0), Ok(()));
        assert_eq!(s.telemetry_rate(), 25.0);
        assert_eq!(get(&mut s, 32.0).1, Some((32, 40_000)));
        assert_eq!(s.set_telemetry_rate(30.0), Ok(()));
        assert!((s.telemetry_rate() - 1000.0 / 33.0).abs() < 1e-9);
        assert_eq!(s.set_telemetry_rate(100.0), Ok(()));
        for bad in [0.0, -5.0, f64::NAN, f64::INFINITY, 100.5, 1000.0, 1e-3] {
            assert_eq!(s.set_telemetry_rate(bad), Err(()), "{bad}");
        }
        assert_eq!(s.telemetry_rate(), 100.0);
        assert_eq!(set(&mut s, 250, -1.0), ACCEPTED);
        assert_eq!(s.telemetry_rate(), 0.0);
    }

    #[test]
    fn rover_messages_follow_due() {
        let mut s = streams();
        let k = Kinematics {
            time_boot_ms: 0,
            position: [1.0, 2.0],
            velocity: [0.0, 0.0],
            heading: 0.0,
        };
        let names: Vec<String> = s
            .due(0.0)
            .rover_messages(&Home::SITL, &k, 3)
            .iter()
            .map(|m| format!("{m:?}").split('(').next().unwrap().to_string())
            .collect();
        assert_eq!(
            names,
            [
                "GLOBAL_POSITION_INT",
                "GPS_RAW_INT",
                "VFR_HUD",
                "SYS_STATUS"
            ]
        );
        assert!(s.due(0.001).rover_messages(&Home::SITL, &k, 3).is_empty());
    }
}
