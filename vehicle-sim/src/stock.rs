//! The stock autopilot profiles of `vehicle-sim` (`--autopilot ardupilot-rover|px4`): what a
//! stock ArduPilot Rover in GUIDED, or a PX4 rover in Offboard, shows a ground station and
//! does with its messages, so that the ground station's stock-follower paths can be tested
//! against something that keeps to those firmwares' rules. The robot under it drives with its
//! firmware's law: the stock Rover law ([`crate::stock_law`], controller `stock-rover`) under
//! `ardupilot-rover`, the PX4 rover law ([`crate::px4_law`], `px4-rover`) under `px4`. Pure:
//! the node ([`crate::node::VehicleNode`]) asks this at each step and for each frame.
//!
//! | | ardupilot-rover | px4 |
//! | --- | --- | --- |
//! | HEARTBEAT | autopilot ARDUPILOTMEGA, type GROUND_ROVER, custom_mode the Rover mode | autopilot PX4, type GROUND_ROVER, custom_mode main mode << 16, sub mode << 24 |
//! | boots | disarmed in HOLD (4) | disarmed in AUTO.LOITER (HOLD) |
//! | DO_SET_MODE | param2 = MANUAL 0, HOLD 4, GUIDED 15: ACCEPTED; other numbers DENIED | param2 main, param3 sub: MANUAL, AUTO.LOITER, OFFBOARD; OFFBOARD TEMPORARILY_REJECTED unless setpoints came at > 2 Hz for >= 1 s |
//! | SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT | only in GUIDED; acceleration not ignored: refused, STATUSTEXT; position given: drive to it (velocity ignored); else velocity: heading and speed, stopped after 3 s without a new one | kept in any mode (the Offboard pre-stream), used in OFFBOARD: position, velocity, both; acceleration taken but not used by the law |
//! | setpoints stop | GUIDED velocity target stale 3 s: stops, stays in GUIDED | OFFBOARD without setpoints for COM_OF_LOSS_T = 1 s: HOLD |
//! | streams | LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT, GPS_RAW_INT, VFR_HUD, SYS_STATUS at 4 Hz; SET_MESSAGE_INTERVAL, REQUEST_MESSAGE, REQUEST_DATA_STREAM | the same |
//!
//! No DEBUG_VECT, no POSITION_TARGET_LOCAL_NED of ours, no time of validity: a target applies
//! on arrival, as both firmwares take it.
//!
//! Fault flags, for tests, on every profile ([`Faults`]): `--refuse arm|mode` answers DENIED,
//! `--ack-only arm|mode` answers ACCEPTED and changes nothing, `--takeover AT[:BACK]` has a
//! "pilot" switch to MANUAL (our own profile: HOLD) at AT seconds of the vehicle's clock and
//! back to GUIDED / OFFBOARD (FORMATION) at BACK.

#![allow(deprecated)] // REQUEST_DATA_STREAM: older ArduPilot ground stations still send it

use crate::controller::Target;
use nalgebra::Vector4;
use proto::autopilot::{ardupilot_rover as apr, px4, Autopilot};
use proto::dialect::{
    MavAutopilot, MavCmd, MavDataStream, MavFrame, MavModeFlag, MavResult, MavSeverity, MavState,
    MavType, PositionTargetTypemask, HEARTBEAT_DATA, STATUSTEXT_DATA,
};
use proto::rover::Home;
use proto::MavMessage;
use serde::Serialize;
use std::str::FromStr;

/// What a fault flag acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultOn {
    /// COMPONENT_ARM_DISARM.
    Arm,
    /// DO_SET_MODE (and SET_MODE).
    Mode,
}

impl FromStr for FaultOn {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "arm" => Ok(FaultOn::Arm),
            "mode" => Ok(FaultOn::Mode),
            _ => Err(format!("unknown fault target `{s}` (allowed: arm, mode)")),
        }
    }
}

/// A pilot taking over at `at` (vehicle clock, s) and handing back at `back`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Takeover {
    /// When the pilot switches to MANUAL [s].
    pub at: f64,
    /// When the pilot switches back to GUIDED / OFFBOARD [s], if ever.
    pub back: Option<f64>,
}

impl FromStr for Takeover {
    type Err = String;
    /// `AT` or `AT:BACK`, seconds, finite, >= 0, BACK after AT.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let num = |v: &str| -> Result<f64, String> {
            match v.trim().parse::<f64>() {
                Ok(x) if x.is_finite() && x >= 0.0 => Ok(x),
                _ => Err(format!(
                    "`{s}`: expected AT[:BACK], seconds, finite and >= 0"
                )),
            }
        };
        let (at, back) = match s.split_once(':') {
            Some((a, b)) => (num(a)?, Some(num(b)?)),
            None => (num(s)?, None),
        };
        if back.is_some_and(|b| b <= at) {
            return Err(format!("`{s}`: BACK must come after AT"));
        }
        Ok(Takeover { at, back })
    }
}

/// The fault flags.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Faults {
    /// Commands answered DENIED.
    pub refuse: Vec<FaultOn>,
    /// Commands answered ACCEPTED that change nothing.
    pub ack_only: Vec<FaultOn>,
    /// A pilot's takeover.
    pub takeover: Option<Takeover>,
}

/// COM_OF_LOSS_T: PX4 leaves Offboard this long without setpoints [s] (default 1).
pub const PX4_OFFBOARD_LOSS: f64 = 1.0;
/// PX4 needs setpoints for this long before it enters Offboard [s].
pub const PX4_PRESTREAM: f64 = 1.0;
/// ... at more than 2 Hz: no gap longer than this [s].
pub const PX4_PRESTREAM_GAP: f64 = 0.5;
/// ArduPilot Rover GUIDED stops when a velocity (heading and speed) target is this old [s].
pub const ARDUPILOT_VELOCITY_TIMEOUT: f64 = 3.0;
/// Default interval of every published stream [s]: 4 Hz.
pub const DEFAULT_STREAM_PERIOD: f64 = 0.25;

/// What a stock target asks of the robot, in the local frame (x north, y east, about home).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StockTarget {
    /// Position to be at [m], if given.
    pub position: Option<[f64; 2]>,
    /// Velocity [m/s], if given.
    pub velocity: Option<[f64; 2]>,
    /// Stop (hold) once the target is this old [s].
    pub timeout: Option<f64>,
}

impl StockTarget {
    /// The `[p*, v*]` the law tracks, `age` seconds after arrival, for a robot at `here`: a
    /// velocity alone is tracked with no position error (heading and speed), a position
    /// alone with zero velocity, both with the position carried along the velocity.
    pub fn target(&self, here: [f64; 2], age: f64) -> Option<Target> {
        let age = age.max(0.0);
        match (self.position, self.velocity) {
            (None, Some(v)) => Some(Vector4::new(here[0], here[1], v[0], v[1])),
            (Some(p), None) => Some(Vector4::new(p[0], p[1], 0.0, 0.0)),
            (Some(p), Some(v)) => Some(Vector4::new(
                p[0] + v[0] * age,
                p[1] + v[1] * age,
                v[0],
                v[1],
            )),
            (None, None) => None,
        }
    }
}

/// What the profile counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct StockCounters {
    /// Targets taken.
    pub targets: u64,
    /// Targets refused (acceleration not ignored, a frame not taken, non-finite values).
    pub refused_targets: u64,
    /// Targets ignored because the mode does not take them (ArduPilot outside GUIDED).
    pub ignored_targets: u64,
    /// OFFBOARD requests refused for want of a setpoint stream.
    pub offboard_refused: u64,
    /// Times Offboard was left for want of setpoints.
    pub offboard_lost: u64,
    /// Times a GUIDED velocity target went stale and the rover stopped.
    pub velocity_timeouts: u64,
}

/// The published streams of a stock profile, by message id.
const STREAMS: [u32; 6] = [32, 30, 33, 24, 74, 1];

/// A stream message of the stock profiles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StockMessage {
    /// LOCAL_POSITION_NED (32).
    LocalPositionNed,
    /// ATTITUDE (30).
    Attitude,
    /// GLOBAL_POSITION_INT (33).
    GlobalPositionInt,
    /// GPS_RAW_INT (24).
    GpsRawInt,
    /// VFR_HUD (74).
    VfrHud,
    /// SYS_STATUS (1).
    SysStatus,
}

impl StockMessage {
    fn from_index(i: usize) -> Self {
        [
            StockMessage::LocalPositionNed,
            StockMessage::Attitude,
            StockMessage::GlobalPositionInt,
            StockMessage::GpsRawInt,
            StockMessage::VfrHud,
            StockMessage::SysStatus,
        ][i]
    }
}

/// A stock autopilot's state: its mode, its streams, the Offboard pre-stream.
#[derive(Debug, Clone)]
pub struct StockProfile {
    autopilot: Autopilot,
    mode: u32,
    step: f64,
    /// Interval per stream [steps], None when off.
    intervals: [Option<u64>; STREAMS.len()],
    requested: [bool; STREAMS.len()],
    heartbeat_requested: bool,
    /// Start of the current unbroken run of setpoints, and the last one's arrival.
    run_start: Option<f64>,
    last_target: Option<f64>,
    /// A GUIDED velocity target whose timeout was not yet reported: its arrival.
    velocity_target: Option<f64>,
    texts: Vec<MavMessage>,
    /// Counters.
    pub counters: StockCounters,
}

/// A mode change the profile made by itself (Offboard loss, a pilot).
pub type ModeChange = u32;

impl StockProfile {
    /// The profile of `autopilot` on control step `step` [s], booted in HOLD; None for our
    /// own (`formation`).
    pub fn new(autopilot: Autopilot, step: f64) -> Option<Self> {
        if autopilot == Autopilot::Formation {
            return None;
        }
        let n = ((DEFAULT_STREAM_PERIOD / step).round() as u64).max(1);
        let mut p = Self {
            autopilot,
            mode: 0,
            step,
            intervals: [Some(n); STREAMS.len()],
            requested: [false; STREAMS.len()],
            heartbeat_requested: false,
            run_start: None,
            last_target: None,
            velocity_target: None,
            texts: Vec::new(),
            counters: StockCounters::default(),
        };
        p.mode = p.hold_mode();
        Some(p)
    }

    /// Its autopilot.
    pub fn autopilot(&self) -> Autopilot {
        self.autopilot
    }

    /// The current mode as HEARTBEAT `custom_mode` carries it.
    pub fn custom_mode(&self) -> u32 {
        self.mode
    }

    /// HOLD's custom_mode.
    pub fn hold_mode(&self) -> u32 {
        match self.autopilot {
            Autopilot::Px4 => px4::custom_mode(px4::MAIN_AUTO, px4::SUB_AUTO_LOITER),
            _ => apr::HOLD,
        }
    }

    /// The mode that follows the ground station (GUIDED, OFFBOARD).
    pub fn follow_mode(&self) -> u32 {
        match self.autopilot {
            Autopilot::Px4 => px4::custom_mode(px4::MAIN_OFFBOARD, 0),
            _ => apr::GUIDED,
        }
    }

    /// MANUAL's custom_mode.
    pub fn manual_mode(&self) -> u32 {
        match self.autopilot {
            Autopilot::Px4 => px4::custom_mode(px4::MAIN_MANUAL, 0),
            _ => apr::MANUAL,
        }
    }

    /// True in GUIDED / OFFBOARD.
    pub fn following(&self) -> bool {
        self.mode == self.follow_mode()
    }

    /// Sets the mode (a pilot, a failsafe, autostart): no checks.
    pub fn force_mode(&mut self, mode: u32) {
        if mode != self.mode {
            self.velocity_target = None;
        }
        self.mode = mode;
    }

    /// HEARTBEAT as the firmware sends it.
    pub fn heartbeat(&self, armed: bool) -> MavMessage {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: self.mode,
            mavtype: MavType::MAV_TYPE_GROUND_ROVER,
            autopilot: match self.autopilot {
                Autopilot::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
                _ => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            },
            base_mode: base,
            system_status: if armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        })
    }

    /// DO_SET_MODE (param1 base mode with CUSTOM_MODE_ENABLED, param2 the Rover mode or PX4's
    /// main mode, param3 PX4's sub mode) at local time `now`: the result, the mode set.
    pub fn set_mode(&mut self, params: [f32; 7], now: f64) -> MavResult {
        let flag = f32::from(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits());
        let whole = |v: f32| v.is_finite() && v >= 0.0 && v.fract() == 0.0 && v < 256.0;
        if !(whole(params[0]) && whole(params[1])) || (params[0] as u32) & (flag as u32) == 0 {
            return MavResult::MAV_RESULT_DENIED;
        }
        let mode = match self.autopilot {
            Autopilot::Px4 => {
                let sub = if whole(params[2]) { params[2] as u8 } else { 0 };
                let main = params[1] as u8;
                match (main, sub) {
                    (px4::MAIN_MANUAL, _) => px4::custom_mode(main, 0),
                    (px4::MAIN_OFFBOARD, _) => px4::custom_mode(main, 0),
                    (px4::MAIN_AUTO, px4::SUB_AUTO_LOITER) => px4::custom_mode(main, sub),
                    _ => return MavResult::MAV_RESULT_DENIED,
                }
            }
            _ => match params[1] as u32 {
                m @ (apr::MANUAL | apr::HOLD | apr::GUIDED) => m,
                _ => return MavResult::MAV_RESULT_DENIED,
            },
        };
        if self.autopilot == Autopilot::Px4
            && mode == self.follow_mode()
            && mode != self.mode
            && !self.streamed(now)
        {
            self.counters.offboard_refused += 1;
            self.text(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Switching to Offboard is currently not available",
            );
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        self.force_mode(mode);
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// True when setpoints have come at more than 2 Hz for at least a second up to `now`.
    fn streamed(&self, now: f64) -> bool {
        match (self.run_start, self.last_target) {
            (Some(start), Some(last)) => {
                now - last <= PX4_PRESTREAM_GAP && last - start >= PX4_PRESTREAM - 1e-9
            }
            _ => false,
        }
    }

    fn text(&mut self, severity: MavSeverity, text: &str) {
        self.texts.push(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: text.into(),
            id: 0,
            chunk_seq: 0,
        }));
    }

    /// STATUSTEXTs to send.
    pub fn take_texts(&mut self) -> Vec<MavMessage> {
        std::mem::take(&mut self.texts)
    }

    /// A SET_POSITION_TARGET_LOCAL_NED or _GLOBAL_INT (already checked to be for this
    /// vehicle and from the ground station) at local time `now`, for a robot at `here` with
    /// heading `heading`: the target to track, or None (refused or ignored, counted).
    pub fn take_target(
        &mut self,
        msg: &MavMessage,
        now: f64,
        here: [f64; 2],
        heading: f64,
        home: &Home,
    ) -> Option<StockTarget> {
        let (mask, frame, pos, vel, acc) = match msg {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) => (
                d.type_mask,
                d.coordinate_frame,
                [d.x as f64, d.y as f64],
                [d.vx as f64, d.vy as f64],
                [d.afx, d.afy],
            ),
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(d) => {
                let (n, e) = local_of(home, d.lat_int as f64 * 1e-7, d.lon_int as f64 * 1e-7);
                (
                    d.type_mask,
                    d.coordinate_frame,
                    [n, e],
                    [d.vx as f64, d.vy as f64],
                    [d.afx, d.afy],
                )
            }
            _ => return None,
        };
        if self.autopilot == Autopilot::Px4 {
            // The stream counts whatever the mode: it is how Offboard is entered.
            match self.last_target {
                Some(last) if now - last <= PX4_PRESTREAM_GAP => {}
                _ => self.run_start = Some(now),
            }
            self.last_target = Some(now);
        }
        if self.autopilot == Autopilot::ArdupilotRover && !self.following() {
            self.counters.ignored_targets += 1;
            return None;
        }
        let ignored = |bits: PositionTargetTypemask| mask.contains(bits);
        use PositionTargetTypemask as M;
        let pos_ignore =
            ignored(M::POSITION_TARGET_TYPEMASK_X_IGNORE | M::POSITION_TARGET_TYPEMASK_Y_IGNORE);
        let vel_ignore =
            ignored(M::POSITION_TARGET_TYPEMASK_VX_IGNORE | M::POSITION_TARGET_TYPEMASK_VY_IGNORE);
        let acc_ignore =
            ignored(M::POSITION_TARGET_TYPEMASK_AX_IGNORE | M::POSITION_TARGET_TYPEMASK_AY_IGNORE);
        #[allow(deprecated)]
        let (global, offset, body) = match frame {
            MavFrame::MAV_FRAME_LOCAL_NED => (false, false, false),
            MavFrame::MAV_FRAME_LOCAL_OFFSET_NED => (false, true, false),
            MavFrame::MAV_FRAME_BODY_NED => (false, true, true),
            MavFrame::MAV_FRAME_BODY_OFFSET_NED => (false, true, true),
            MavFrame::MAV_FRAME_GLOBAL
            | MavFrame::MAV_FRAME_GLOBAL_INT
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
            | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT
            | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT => (true, false, false),
            _ => {
                self.counters.refused_targets += 1;
                return None;
            }
        };
        let is_global_msg = matches!(msg, MavMessage::SET_POSITION_TARGET_GLOBAL_INT(_));
        if global != is_global_msg {
            self.counters.refused_targets += 1;
            return None;
        }
        if self.autopilot == Autopilot::ArdupilotRover && !acc_ignore {
            self.counters.refused_targets += 1;
            self.text(MavSeverity::MAV_SEVERITY_WARNING, "acc ignore must be set");
            return None;
        }
        let _ = acc;
        let rotate = |v: [f64; 2]| {
            if body {
                let (s, c) = heading.sin_cos();
                [c * v[0] - s * v[1], s * v[0] + c * v[1]]
            } else {
                v
            }
        };
        let position = (!pos_ignore).then(|| {
            let p = rotate(pos);
            if offset {
                [here[0] + p[0], here[1] + p[1]]
            } else {
                p
            }
        });
        let velocity = (!vel_ignore).then(|| rotate(vel));
        let finite = |v: Option<[f64; 2]>| v.is_none_or(|v| v.iter().all(|x| x.is_finite()));
        if !(finite(position) && finite(velocity)) || (position.is_none() && velocity.is_none()) {
            self.counters.refused_targets += 1;
            return None;
        }
        self.counters.targets += 1;
        let target = match self.autopilot {
            // Rover: a position is driven to alone (velocity ignored); a velocity becomes a
            // heading and a speed that go stale after 3 s.
            Autopilot::ArdupilotRover => match position {
                Some(p) => {
                    self.velocity_target = None;
                    StockTarget {
                        position: Some(p),
                        velocity: None,
                        timeout: None,
                    }
                }
                None => {
                    self.velocity_target = Some(now);
                    StockTarget {
                        position: None,
                        velocity,
                        timeout: Some(ARDUPILOT_VELOCITY_TIMEOUT),
                    }
                }
            },
            _ => StockTarget {
                position,
                velocity,
                timeout: None,
            },
        };
        Some(target)
    }

    /// What happens by itself at local time `now`: Offboard loss (PX4), the report of a
    /// stale velocity target (ArduPilot). Returns a mode the profile switched to.
    pub fn poll(&mut self, now: f64) -> Option<ModeChange> {
        if let Some(at) = self.velocity_target {
            if now - at > ARDUPILOT_VELOCITY_TIMEOUT {
                self.velocity_target = None;
                self.counters.velocity_timeouts += 1;
                self.text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "target not received last 3secs, stopping",
                );
            }
        }
        if self.autopilot == Autopilot::Px4 && self.following() {
            let lost = self.last_target.is_none_or(|t| now - t > PX4_OFFBOARD_LOSS);
            if lost {
                self.counters.offboard_lost += 1;
                self.text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Failsafe: Offboard lost, Hold",
                );
                let hold = self.hold_mode();
                self.force_mode(hold);
                return Some(hold);
            }
        }
        None
    }

    /// Which streams go out at the step starting at `t` (scheduled or requested once), and
    /// whether a HEARTBEAT was requested.
    pub fn due(&mut self, t: f64) -> (Vec<StockMessage>, bool) {
        let k = (t / self.step).round() as u64;
        let mut out = Vec::new();
        for i in 0..STREAMS.len() {
            let on = matches!(self.intervals[i], Some(n) if k.is_multiple_of(n));
            if on || self.requested[i] {
                out.push(StockMessage::from_index(i));
            }
        }
        self.requested = [false; STREAMS.len()];
        (out, std::mem::take(&mut self.heartbeat_requested))
    }

    /// The interval of stream message `id` [µs], None when off or not published.
    pub fn interval_us(&self, id: u32) -> Option<f64> {
        let i = STREAMS.iter().position(|s| *s == id)?;
        self.intervals[i].map(|n| n as f64 * self.step * 1e6)
    }

    fn steps(&self, seconds: f64) -> u64 {
        ((seconds / self.step).round() as u64).clamp(1, (60.0 / self.step) as u64)
    }

    /// SET_MESSAGE_INTERVAL and REQUEST_MESSAGE; None for any other command.
    pub fn command(&mut self, command: MavCmd, params: [f32; 7]) -> Option<MavResult> {
        let id = |v: f32| (v.is_finite() && v >= 0.0 && v.fract() == 0.0).then_some(v as u32);
        match command {
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let Some(msg) = id(params[0]) else {
                    return Some(MavResult::MAV_RESULT_DENIED);
                };
                let us = params[1];
                if msg == 0 {
                    return Some(if us == 0.0 || us == 1e6 {
                        MavResult::MAV_RESULT_ACCEPTED
                    } else {
                        MavResult::MAV_RESULT_DENIED
                    });
                }
                let Some(i) = STREAMS.iter().position(|s| *s == msg) else {
                    return Some(MavResult::MAV_RESULT_DENIED);
                };
                self.intervals[i] = if us == -1.0 {
                    None
                } else if us == 0.0 {
                    Some(self.steps(DEFAULT_STREAM_PERIOD))
                } else if us.is_finite() && us > 0.0 {
                    Some(self.steps(us as f64 * 1e-6))
                } else {
                    return Some(MavResult::MAV_RESULT_DENIED);
                };
                Some(MavResult::MAV_RESULT_ACCEPTED)
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let Some(msg) = id(params[0]) else {
                    return Some(MavResult::MAV_RESULT_DENIED);
                };
                if msg == 0 {
                    self.heartbeat_requested = true;
                    return Some(MavResult::MAV_RESULT_ACCEPTED);
                }
                match STREAMS.iter().position(|s| *s == msg) {
                    Some(i) => {
                        self.requested[i] = true;
                        Some(MavResult::MAV_RESULT_ACCEPTED)
                    }
                    None => Some(MavResult::MAV_RESULT_DENIED),
                }
            }
            _ => None,
        }
    }

    /// REQUEST_DATA_STREAM, as ArduPilot groups its streams: ALL, EXTENDED_STATUS
    /// (SYS_STATUS, GPS_RAW_INT), POSITION (GLOBAL_POSITION_INT, LOCAL_POSITION_NED), EXTRA1
    /// (ATTITUDE), EXTRA2 (VFR_HUD); rate [Hz], 0 or stop: off.
    pub fn request_data_stream(&mut self, stream: MavDataStream, rate_hz: u16, start: bool) {
        let ids: &[u32] = match stream {
            MavDataStream::MAV_DATA_STREAM_ALL => &STREAMS,
            MavDataStream::MAV_DATA_STREAM_EXTENDED_STATUS => &[1, 24],
            MavDataStream::MAV_DATA_STREAM_POSITION => &[33, 32],
            MavDataStream::MAV_DATA_STREAM_EXTRA1 => &[30],
            MavDataStream::MAV_DATA_STREAM_EXTRA2 => &[74],
            _ => &[],
        };
        let interval = (start && rate_hz > 0).then(|| self.steps(1.0 / f64::from(rate_hz)));
        for id in ids {
            if let Some(i) = STREAMS.iter().position(|s| s == id) {
                self.intervals[i] = interval;
            }
        }
    }
}

/// North and east [m] of `lat`, `lon` [deg] about `home` (on its altitude), on WGS84: the
/// inverse of [`Home::to_geodetic`].
pub fn local_of(home: &Home, lat: f64, lon: f64) -> (f64, f64) {
    let (n, e, _d) = map_3d::geodetic2ned(
        lat.to_radians(),
        lon.to_radians(),
        home.alt(),
        home.lat().to_radians(),
        home.lon().to_radians(),
        home.alt(),
        map_3d::Ellipsoid::WGS84,
    );
    (n, e)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn local_of_inverts_to_geodetic() {
        let home = Home::SITL;
        for (n, e) in [(0.0, 0.0), (3.0, -4.0), (250.0, 700.0)] {
            let (lat, lon) = home.to_geodetic(n, e);
            let (n2, e2) = local_of(&home, lat, lon);
            assert!((n2 - n).abs() < 1e-3 && (e2 - e).abs() < 1e-3, "{n2} {e2}");
        }
    }

    #[test]
    fn takeover_and_fault_flags_parse() {
        assert_eq!(
            "5".parse::<Takeover>().unwrap(),
            Takeover {
                at: 5.0,
                back: None
            }
        );
        assert_eq!(
            "5:8.5".parse::<Takeover>().unwrap(),
            Takeover {
                at: 5.0,
                back: Some(8.5)
            }
        );
        assert!("8:5".parse::<Takeover>().is_err());
        assert!("-1".parse::<Takeover>().is_err());
        assert!("x".parse::<Takeover>().is_err());
        assert_eq!("arm".parse::<FaultOn>().unwrap(), FaultOn::Arm);
        assert!("fly".parse::<FaultOn>().unwrap_err().contains("arm, mode"));
    }
}
