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
//! | boots | disarmed, INITIALISING (16) for 1.4 s, then MANUAL (0); no position until 8.9 s; arming FAILED (reason in a STATUSTEXT) until 41.1 s ([`StockBoot`], `--armable-after`) | disarmed in AUTO.LOITER (HOLD) |
//! | DO_SET_MODE | param2 = MANUAL 0, HOLD 4, GUIDED 15: ACCEPTED (replaced by MANUAL when the boot ends); other numbers DENIED | param2 main, param3 sub: MANUAL, AUTO.LOITER, OFFBOARD; OFFBOARD TEMPORARILY_REJECTED unless setpoints came at > 2 Hz for >= 1 s |
//! | SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT | only in GUIDED; acceleration not ignored: refused, STATUSTEXT; position given: drive to it (velocity ignored); else velocity alone: heading and speed; velocity with yaw rate: turn rate and signed speed (vx's sign); with yaw: heading and signed speed; stopped after 3 s without a new one | kept in any mode (the Offboard pre-stream), used in OFFBOARD: position, velocity, both; acceleration taken but not used by the law |
//! | setpoints stop | GUIDED velocity target stale 3 s: stops, stays in GUIDED | OFFBOARD without setpoints for COM_OF_LOSS_T = 1 s: HOLD |
//! | estimator ([`StockProfile::estimator`]) | heading and velocity [`ARDUPILOT_YAW_OFFSET`] clockwise of the truth, wandering about it by [`ARDUPILOT_YAW_WANDER`]; speed [`ARDUPILOT_SPEED_SCALE`] of the truth, and its speed loop runs on that | heading [`PX4_YAW_BIAS`] off the truth, wandering by [`PX4_YAW_WANDER`], and its law steers by it; velocity as it is |
//! | mission protocol, fence ([`crate::stock_fence`]) | uploads of MISSION, FENCE, RALLY answered as the firmware answers them; `FENCE_*` parameters; with the polygon fence on, the speed cut towards its edges (stops at `FENCE_MARGIN`), a breach armed: HOLD | not answered |
//! | streams | LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT, GPS_RAW_INT, VFR_HUD, SYS_STATUS at 1 Hz; SET_MESSAGE_INTERVAL (an interval under 25 ms DENIED "too fast"), REQUEST_MESSAGE, REQUEST_DATA_STREAM | at 4 Hz; the same requests |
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
pub use crate::firmware::{
    Px4LossAction, ARDUPILOT_FAILSAFE_PARAMS, ARDUPILOT_LOOP_PERIOD_US, ARDUPILOT_SPEED_SCALE,
    ARDUPILOT_STREAM_PERIOD, ARDUPILOT_VELOCITY_TIMEOUT, ARDUPILOT_YAW_OFFSET,
    ARDUPILOT_YAW_WANDER, DEFAULT_STREAM_PERIOD, PX4_FAILSAFE_PARAMS, PX4_MODE_STREAM_PERIODS,
    PX4_OFFBOARD_LOSS, PX4_PRESTREAM, PX4_PRESTREAM_GAP, PX4_RTL_ARRIVED, PX4_RTL_DISARM_AFTER,
    PX4_STREAM_PERIODS, PX4_YAW_BIAS, PX4_YAW_WANDER,
};
pub use crate::stock_faults::{FaultOn, Faults, StockBoot, Takeover};
use crate::stock_fence::{StockFence, ARDUPILOT_FENCE_PARAMS};
use crate::stock_law::DriveTurn;
use crate::streams::Published;
use crate::wander::{yaw_wander, Wander};
use nalgebra::Vector4;
use proto::autopilot::{ardupilot_rover as apr, px4, Autopilot};
use proto::dialect::{
    MavAutopilot, MavCmd, MavDataStream, MavFrame, MavModeFlag, MavParamType, MavResult,
    MavSeverity, MavState, MavType, PositionTargetTypemask, HEARTBEAT_DATA, PARAM_VALUE_DATA,
};
use proto::rover::{Estimator, Home};
use proto::MavMessage;
use serde::Serialize;

/// What a stock target asks of the robot, in the local frame (x north, y east, about home).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StockTarget {
    /// Position to be at [m], if given.
    pub position: Option<[f64; 2]>,
    /// Velocity [m/s], if given.
    pub velocity: Option<[f64; 2]>,
    /// ArduPilot GUIDED's signed-speed forms: a speed [m/s] (negative: backwards) with a turn
    /// rate or a heading; when given, tracked instead of `position` and `velocity`.
    pub drive: Option<(f64, DriveTurn)>,
    /// Stop (hold) once the target is this old [s].
    pub timeout: Option<f64>,
}

impl StockTarget {
    /// A position alone, held there.
    pub fn at(position: [f64; 2]) -> Self {
        Self {
            position: Some(position),
            ..Self::default()
        }
    }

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
    /// Times PX4's Offboard loss disarmed it (`COM_OBL_RC_ACT` Disarm or Terminate).
    pub loss_disarms: u64,
}

/// The published streams of a stock profile.
const STREAMS: [Published; 6] = [
    Published::LocalPositionNed,
    Published::Attitude,
    Published::GlobalPositionInt,
    Published::GpsRawInt,
    Published::VfrHud,
    Published::SysStatus,
];

/// The index in [`STREAMS`] of message id `id`.
fn stream_index(id: u32) -> Option<usize> {
    STREAMS.iter().position(|s| s.id() == id)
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
    /// The id of its last chunked STATUSTEXT.
    text_id: u16,
    /// ArduPilot: its failsafe parameters' values, in [`ARDUPILOT_FAILSAFE_PARAMS`]' order.
    fs: [f64; 4],
    /// PX4: its failsafe parameters' values, in [`PX4_FAILSAFE_PARAMS`]' order.
    px4_fs: [f64; 5],
    /// Armed (the node says so each step): failsafes act only then.
    armed: bool,
    /// PX4 in RTL within [`PX4_RTL_ARRIVED`] of home since then [s].
    arrived_since: Option<f64>,
    /// A failsafe disarmed it: the node disarms at its next step.
    disarm_pending: bool,
    /// PX4: the mode the ground station last chose (what it is back in once a failsafe is
    /// over: disarmed after RTL, the heartbeat shows OFFBOARD again).
    chosen: u32,
    /// When the ground station's last heartbeat came, when its loss began, and whether the
    /// failsafe acted.
    last_gcs: Option<f64>,
    fs_since: Option<f64>,
    fs_triggered: bool,
    /// How it comes up after boot.
    boot: StockBoot,
    /// Its boot is over (past INITIALISING) and its EKF is active (each reported once).
    initialised: bool,
    ekf_reported: bool,
    /// Its estimator's heading wander ([`ARDUPILOT_YAW_WANDER`], [`PX4_YAW_WANDER`]).
    wander: Wander,
    /// ArduPilot: its fence, the mission protocol's uploads and the `FENCE_*` parameters.
    pub fence: StockFence,
    /// Counters.
    pub counters: StockCounters,
}

/// A mode change the profile made by itself (Offboard loss, a pilot).
pub type ModeChange = u32;

impl StockProfile {
    /// The profile of `autopilot` on control step `step` [s], booted in HOLD; None for our
    /// own (`formation`).
    pub fn new(autopilot: Autopilot, step: f64) -> Option<Self> {
        Self::with_boot(autopilot, step, StockBoot::armable_after(autopilot, None))
    }

    /// [`StockProfile::new`] that comes up as `boot` says.
    pub fn with_boot(autopilot: Autopilot, step: f64, boot: StockBoot) -> Option<Self> {
        if autopilot == Autopilot::Formation {
            return None;
        }
        let periods = match autopilot {
            Autopilot::ArdupilotRover => [ARDUPILOT_STREAM_PERIOD; STREAMS.len()],
            Autopilot::Px4 => PX4_STREAM_PERIODS,
            _ => [DEFAULT_STREAM_PERIOD; STREAMS.len()],
        };
        let intervals = periods.map(|period| Some(((period / step).round() as u64).max(1)));
        let mut p = Self {
            autopilot,
            mode: 0,
            step,
            intervals,
            requested: [false; STREAMS.len()],
            heartbeat_requested: false,
            run_start: None,
            last_target: None,
            velocity_target: None,
            texts: Vec::new(),
            text_id: 0,
            fs: ARDUPILOT_FAILSAFE_PARAMS.map(|(_, v, _)| v),
            px4_fs: PX4_FAILSAFE_PARAMS.map(|(_, v, _)| v),
            armed: false,
            arrived_since: None,
            disarm_pending: false,
            chosen: 0,
            last_gcs: None,
            fs_since: None,
            fs_triggered: false,
            boot,
            initialised: false,
            ekf_reported: false,
            wander: Wander::new(yaw_wander(autopilot), step, 0),
            fence: StockFence::new(),
            counters: StockCounters::default(),
        };
        p.mode = match autopilot {
            Autopilot::ArdupilotRover if boot.initialised > 0.0 => apr::INITIALISING,
            Autopilot::ArdupilotRover => apr::MANUAL,
            _ => p.hold_mode(),
        };
        p.initialised = p.mode != apr::INITIALISING || autopilot != Autopilot::ArdupilotRover;
        p.chosen = p.mode;
        Some(p)
    }

    /// A HEARTBEAT from the ground station arrived at `now`.
    pub fn gcs_heartbeat(&mut self, now: f64) {
        self.last_gcs = Some(now);
    }

    /// PARAM_REQUEST_READ (`value` None) or PARAM_SET of one of its failsafe parameters
    /// ([`ARDUPILOT_FAILSAFE_PARAMS`], [`PX4_FAILSAFE_PARAMS`]) or, on ArduPilot, its fence
    /// parameters ([`ARDUPILOT_FENCE_PARAMS`]): the PARAM_VALUE that answers it; None for any
    /// other name, which our own parameters then answer. PX4's integers travel bytewise, both
    /// ways; ArduPilot's go as floats and are stored as `AP_Param::set_float` stores them
    /// (rounded 0.01 away from zero, then cut to whole).
    pub fn param(&mut self, name: &str, value: Option<f32>) -> Option<MavMessage> {
        type Table = [(&'static str, f64, MavParamType)];
        let in_fs = ARDUPILOT_FAILSAFE_PARAMS.iter().any(|(n, _, _)| *n == name);
        let (table, values, bytewise, offset, count): (&Table, &mut [f64], bool, usize, usize) =
            match self.autopilot {
                Autopilot::Px4 => (&PX4_FAILSAFE_PARAMS, &mut self.px4_fs, true, 0, 5),
                Autopilot::ArdupilotRover if in_fs => {
                    (&ARDUPILOT_FAILSAFE_PARAMS, &mut self.fs, false, 0, 8)
                }
                Autopilot::ArdupilotRover => {
                    (&ARDUPILOT_FENCE_PARAMS, &mut self.fence.params, false, 4, 8)
                }
                _ => return None,
            };
        let i = table.iter().position(|(n, _, _)| *n == name)?;
        let (n, _, ty) = table[i];
        let real = ty == MavParamType::MAV_PARAM_TYPE_REAL32;
        let int = bytewise && !real;
        if let Some(v) = value {
            let v = if int {
                f64::from(v.to_bits() as i32)
            } else if !real && v.is_finite() {
                let v = f64::from(v);
                (v + 0.01f64.copysign(v)).trunc()
            } else {
                f64::from(v)
            };
            if v.is_finite() {
                values[i] = v;
            }
        }
        let x = values[i];
        let param_value = if int {
            f32::from_bits(x as i32 as u32)
        } else {
            x as f32
        };
        Some(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value,
            param_count: count as u16,
            param_index: (offset + i) as u16,
            param_id: n.into(),
            param_type: ty,
        }))
    }

    /// ArduPilot's fence at local time `now`, the rover at `here` (local): the uploads'
    /// resent requests and timeouts, and with the fence on the breach check of an armed rover
    /// (`Rover::fence_check`): outside the polygon, `FENCE_ACTION` (any but 0) puts it in
    /// HOLD. Returns that mode change, and the messages to send.
    pub fn poll_fence(
        &mut self,
        now: f64,
        here: [f64; 2],
    ) -> (Option<ModeChange>, Vec<MavMessage>) {
        if self.autopilot != Autopilot::ArdupilotRover {
            return (None, Vec::new());
        }
        self.fence.poll(now);
        let mut change = None;
        if self.armed && self.fence.breach(here) {
            let hold = self.hold_mode();
            if self.mode != hold {
                self.force_mode(hold);
                change = Some(hold);
            }
        }
        for (severity, text) in self.fence.take_texts() {
            self.text(severity, &text);
        }
        (change, self.fence.take_out())
    }

    /// The fence's speed limits for the law at `here` (local), when it is ArduPilot's, armed
    /// and the fence is on ([`StockFence::limits`]).
    pub fn avoid_limits(&self, here: [f64; 2]) -> Option<crate::stock_fence::AvoidLimits> {
        (self.autopilot == Autopilot::ArdupilotRover && self.armed)
            .then(|| self.fence.limits(here))
            .flatten()
    }

    /// What PX4 does when Offboard is lost, from its parameters.
    pub fn px4_loss_action(&self) -> Px4LossAction {
        Px4LossAction::of(self.px4_fs[1], self.px4_fs[2])
    }

    /// The node's word on arming, each step.
    pub fn set_armed(&mut self, armed: bool) {
        if !armed {
            self.arrived_since = None;
        }
        self.armed = armed;
    }

    /// RTL's custom_mode (PX4: AUTO.RTL).
    pub fn rtl_mode(&self) -> u32 {
        px4::custom_mode(px4::MAIN_AUTO, px4::SUB_AUTO_RTL)
    }

    /// True in PX4's AUTO.RTL.
    pub fn returning(&self) -> bool {
        self.autopilot == Autopilot::Px4 && self.mode == self.rtl_mode()
    }

    /// PX4 in RTL at `now`, `distance` [m] from home: true when it is to disarm (landed there
    /// for [`PX4_RTL_DISARM_AFTER`]); its mode is then the one last chosen again.
    pub fn rtl_landed(&mut self, now: f64, distance: f64) -> bool {
        if !(self.returning() && self.armed) {
            self.arrived_since = None;
            return false;
        }
        if distance.is_nan() || distance >= PX4_RTL_ARRIVED {
            self.arrived_since = None;
            return false;
        }
        let since = *self.arrived_since.get_or_insert(now);
        if now - since < PX4_RTL_DISARM_AFTER {
            return false;
        }
        self.arrived_since = None;
        self.text(MavSeverity::MAV_SEVERITY_INFO, "Landing detected");
        self.text(MavSeverity::MAV_SEVERITY_INFO, "Disarmed by landing");
        let chosen = self.chosen;
        self.force_mode(chosen);
        true
    }

    /// True once after a failsafe disarmed it.
    pub fn take_disarm(&mut self) -> bool {
        std::mem::take(&mut self.disarm_pending)
    }

    /// ArduPilot's GCS failsafe at `now` (`Rover::gcs_failsafe_check`, `failsafe_trigger`):
    /// enabled and the ground station heard once, its heartbeats missing for
    /// `FS_GCS_TIMEOUT` and that for `FS_TIMEOUT` more: `FS_ACTION` (here Hold for any action
    /// but none) and the STATUSTEXT "Radio Failsafe", as the SITL says: the action is taken by
    /// whichever check first calls `failsafe_trigger` once `FS_TIMEOUT` passed, and that is
    /// the 50 Hz radio check (`read_radio`), which names itself, before the 10 Hz GCS check; a
    /// heartbeat again: "GCS Failsafe Cleared".
    fn gcs_failsafe(&mut self, now: f64) -> Option<ModeChange> {
        let [enable, gcs_timeout, fs_timeout, action] = self.fs;
        let last = self.last_gcs?;
        if self.autopilot != Autopilot::ArdupilotRover || enable == 0.0 {
            return None;
        }
        if now - last < gcs_timeout {
            self.fs_since = None;
            if std::mem::take(&mut self.fs_triggered) {
                self.text(MavSeverity::MAV_SEVERITY_INFO, "GCS Failsafe Cleared");
            }
            return None;
        }
        let since = *self.fs_since.get_or_insert(now);
        let hold = self.hold_mode();
        if self.fs_triggered || now - since <= fs_timeout || self.mode == hold {
            return None;
        }
        self.fs_triggered = true;
        self.text(MavSeverity::MAV_SEVERITY_WARNING, "Radio Failsafe");
        if action == 0.0 {
            return None;
        }
        self.force_mode(hold);
        Some(hold)
    }

    /// How its estimator gives its heading and velocity at `t` [s]. ArduPilot: both
    /// [`ARDUPILOT_YAW_OFFSET`] clockwise of the truth, wandering about it by
    /// [`ARDUPILOT_YAW_WANDER`], the speed [`ARDUPILOT_SPEED_SCALE`] of the truth. PX4: the
    /// heading [`PX4_YAW_BIAS`] off the truth, wandering by [`PX4_YAW_WANDER`] (its law steers
    /// by it), the velocity as it is (the SIH's own disagrees with its positions in ways
    /// nothing here uses: docs/rovers.md).
    pub fn estimator(&mut self, t: f64) -> Estimator {
        match self.autopilot {
            Autopilot::ArdupilotRover => {
                let yaw = ARDUPILOT_YAW_OFFSET + self.wander.at(t);
                Estimator {
                    heading_offset: yaw,
                    velocity_offset: yaw,
                    speed_scale: ARDUPILOT_SPEED_SCALE,
                }
            }
            Autopilot::Px4 => Estimator {
                heading_offset: PX4_YAW_BIAS + self.wander.at(t),
                ..Estimator::EXACT
            },
            _ => Estimator::EXACT,
        }
    }

    /// Seeds its estimator's wander (by the vehicle's system id, so that two vehicles do not
    /// wander alike and a run is the same each time).
    pub fn seed(&mut self, seed: u64) {
        self.wander = Wander::new(yaw_wander(self.autopilot), self.step, seed);
    }

    /// True while it has no position yet (its GPS has no fix: GLOBAL_POSITION_INT at 0, 0).
    pub fn no_fix(&self, now: f64) -> bool {
        now < self.boot.fix
    }

    /// Whether SYS_STATUS says its pre-arm checks pass at `now`.
    pub fn prearm_healthy(&self, now: f64) -> bool {
        now >= self.boot.prearm_healthy
    }

    /// An arming request at `now`: FAILED while its checks fail (before [`StockBoot::armable`]),
    /// with the firmware's reason as a STATUSTEXT; None once arming may go ahead.
    pub fn arm_refusal(&mut self, now: f64) -> Option<MavResult> {
        if now >= self.boot.armable {
            return None;
        }
        let why = match self.autopilot {
            Autopilot::ArdupilotRover if now < self.boot.initialised => {
                "Arm: System not initialised"
            }
            Autopilot::ArdupilotRover if now < self.boot.fix => "Arm: AHRS: waiting for home",
            Autopilot::ArdupilotRover => "Arm: AHRS: not using configured AHRS type",
            _ => "Arming denied: Resolve system health failures first",
        };
        self.text(MavSeverity::MAV_SEVERITY_CRITICAL, why);
        Some(match self.autopilot {
            Autopilot::Px4 => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
            _ => MavResult::MAV_RESULT_FAILED,
        })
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
                    (px4::MAIN_MANUAL | px4::MAIN_OFFBOARD, _) => px4::custom_mode(main, 0),
                    (px4::MAIN_AUTO, px4::SUB_AUTO_LOITER | px4::SUB_AUTO_RTL) => {
                        px4::custom_mode(main, sub)
                    }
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
        self.chosen = mode;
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

    /// Queues a STATUSTEXT: one message for up to 50 bytes; a longer text in 50-byte chunks
    /// sharing a non-zero id, numbered by `chunk_seq`, the last one shorter than the field (a
    /// NUL ends it), as ArduPilot sends them.
    fn text(&mut self, severity: MavSeverity, text: &str) {
        if text.len() > 50 {
            self.text_id = self.text_id.wrapping_add(1).max(1);
        }
        self.texts
            .extend(proto::rover::statustext(severity, text, self.text_id));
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
        let (mask, frame, pos, vel, (yaw, rate)) = match msg {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) => (
                d.type_mask,
                d.coordinate_frame,
                [d.x as f64, d.y as f64],
                [d.vx as f64, d.vy as f64],
                (d.yaw, d.yaw_rate),
            ),
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(d) => {
                let (n, e) = local_of(home, d.lat_int as f64 * 1e-7, d.lon_int as f64 * 1e-7);
                (
                    d.type_mask,
                    d.coordinate_frame,
                    [n, e],
                    [d.vx as f64, d.vy as f64],
                    (d.yaw, d.yaw_rate),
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
        if (self.autopilot == Autopilot::ArdupilotRover && !self.following()) || self.returning() {
            // PX4 in RTL drives home whatever it is sent.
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
            MavFrame::MAV_FRAME_BODY_NED | MavFrame::MAV_FRAME_BODY_OFFSET_NED => {
                (false, true, true)
            }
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
        let turns = !mask.contains(
            M::POSITION_TARGET_TYPEMASK_YAW_IGNORE | M::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
        ) && self.autopilot == Autopilot::ArdupilotRover;
        if !(finite(position) && finite(velocity))
            || (position.is_none() && velocity.is_none() && !turns)
        {
            self.counters.refused_targets += 1;
            return None;
        }
        self.counters.targets += 1;
        let target = match self.autopilot {
            // Rover (`handle_set_position_target_local_ned`): a position is driven to alone
            // (velocity ignored); a velocity alone becomes a heading and a speed; a velocity
            // with a yaw rate a turn rate and a speed, with a yaw a heading and a speed, the
            // speed the velocity's length signed by vx (backwards when negative), capped at
            // WP_SPEED; each goes stale after 3 s.
            Autopilot::ArdupilotRover => match position {
                Some(p) => {
                    self.velocity_target = None;
                    StockTarget::at(p)
                }
                None => {
                    let yaw_ignore = ignored(M::POSITION_TARGET_TYPEMASK_YAW_IGNORE);
                    let rate_ignore = ignored(M::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE);
                    let turning = !(yaw_ignore && rate_ignore);
                    let v = velocity.unwrap_or([0.0, 0.0]);
                    let sign = if turning && v[0] < 0.0 { -1.0 } else { 1.0 };
                    let speed = sign * v[0].hypot(v[1]);
                    let yaw = if body {
                        f64::from(yaw) + heading
                    } else {
                        f64::from(yaw)
                    };
                    let drive = match (yaw_ignore, rate_ignore) {
                        (false, _) => Some((speed, DriveTurn::Heading(yaw))),
                        (true, false) => Some((speed, DriveTurn::Rate(f64::from(rate)))),
                        (true, true) => None,
                    };
                    if drive.is_some_and(|(sp, t)| {
                        !sp.is_finite()
                            || !matches!(t, DriveTurn::Rate(x) | DriveTurn::Heading(x) if x.is_finite())
                    }) {
                        self.counters.refused_targets += 1;
                        return None;
                    }
                    self.velocity_target = Some(now);
                    StockTarget {
                        position: None,
                        velocity: drive.is_none().then_some(v),
                        drive,
                        timeout: Some(ARDUPILOT_VELOCITY_TIMEOUT),
                    }
                }
            },
            _ => StockTarget {
                position,
                velocity,
                ..StockTarget::default()
            },
        };
        Some(target)
    }

    /// What happens by itself at local time `now`: Offboard loss (PX4), the report of a
    /// stale velocity target (ArduPilot). Returns a mode the profile switched to.
    pub fn poll(&mut self, now: f64) -> Option<ModeChange> {
        if self.autopilot == Autopilot::ArdupilotRover
            && !self.ekf_reported
            && now >= self.boot.armable
        {
            self.ekf_reported = true;
            if self.boot.armable > 0.0 {
                self.text(MavSeverity::MAV_SEVERITY_INFO, "AHRS: EKF3 active");
            }
        }
        if !self.initialised && now >= self.boot.initialised {
            // Booted: ArduPilot sets its INITIAL_MODE (MANUAL), whatever was asked meanwhile.
            self.initialised = true;
            self.text(MavSeverity::MAV_SEVERITY_INFO, "ArduPilot Ready");
            let manual = self.manual_mode();
            self.force_mode(manual);
            return Some(manual);
        }
        if let Some(change) = self.gcs_failsafe(now) {
            return Some(change);
        }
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
        if self.autopilot == Autopilot::Px4 && self.following() && self.armed {
            let limit = self.px4_fs[0];
            let lost = self.last_target.is_none_or(|t| now - t > limit);
            if lost {
                self.counters.offboard_lost += 1;
                let action = self.px4_loss_action();
                let (text, mut mode) = match action {
                    Px4LossAction::Hold => ("Failsafe: Offboard lost, Hold", self.hold_mode()),
                    Px4LossAction::Return => ("Failsafe: Offboard lost, Return", self.rtl_mode()),
                    Px4LossAction::Disarm => ("Failsafe: Offboard lost, Disarm", self.mode),
                };
                self.text(MavSeverity::MAV_SEVERITY_CRITICAL, text);
                if action == Px4LossAction::Disarm {
                    self.counters.loss_disarms += 1;
                    self.disarm_pending = true;
                    mode = self.hold_mode();
                }
                self.force_mode(mode);
                return Some(mode);
            }
        }
        None
    }

    /// Which streams go out at the step starting at `t` (scheduled or requested once), and
    /// whether a HEARTBEAT was requested.
    pub fn due(&mut self, t: f64) -> (Vec<Published>, bool) {
        let k = (t / self.step).round() as u64;
        let mut out = Vec::new();
        for (i, message) in STREAMS.iter().enumerate() {
            let on = matches!(self.intervals[i], Some(n) if k.is_multiple_of(n));
            if on || self.requested[i] {
                out.push(*message);
            }
        }
        self.requested = [false; STREAMS.len()];
        (out, std::mem::take(&mut self.heartbeat_requested))
    }

    /// The interval of stream message `id` [µs], None when off or not published.
    pub fn interval_us(&self, id: u32) -> Option<f64> {
        let i = stream_index(id)?;
        self.intervals[i].map(|n| n as f64 * self.step * 1e6)
    }

    fn steps(&self, seconds: f64) -> u64 {
        ((seconds / self.step).round() as u64).clamp(1, (60.0 / self.step) as u64)
    }

    /// SET_MESSAGE_INTERVAL and REQUEST_MESSAGE; None for any other command. What ArduPilot
    /// refuses with DENIED, PX4 answers FAILED (measured: an unknown message, HEARTBEAT, a
    /// response target in param7).
    pub fn command(&mut self, command: MavCmd, params: [f32; 7]) -> Option<MavResult> {
        let result = self.stream_command(command, params);
        match (self.autopilot, result) {
            (Autopilot::Px4, Some(MavResult::MAV_RESULT_DENIED)) => {
                Some(MavResult::MAV_RESULT_FAILED)
            }
            _ => result,
        }
    }

    fn stream_command(&mut self, command: MavCmd, params: [f32; 7]) -> Option<MavResult> {
        let id = |v: f32| (v.is_finite() && v >= 0.0 && v.fract() == 0.0).then_some(v as u32);
        match command {
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let Some(msg) = id(params[0]) else {
                    return Some(MavResult::MAV_RESULT_DENIED);
                };
                let us = params[1];
                if msg == 0 {
                    // HEARTBEAT: ArduPilot takes its default (1 Hz) alone, PX4 nothing.
                    let default = us == 0.0 || us == 1e6;
                    return Some(if default && self.autopilot != Autopilot::Px4 {
                        MavResult::MAV_RESULT_ACCEPTED
                    } else {
                        MavResult::MAV_RESULT_DENIED
                    });
                }
                let Some(i) = stream_index(msg) else {
                    return Some(MavResult::MAV_RESULT_DENIED);
                };
                if self.autopilot == Autopilot::Px4 && params[6] != 0.0 {
                    // PX4 takes no response target (param7).
                    return Some(MavResult::MAV_RESULT_DENIED);
                }
                if self.autopilot == Autopilot::ArdupilotRover && us > 0.0 && us.is_finite() {
                    // Whole milliseconds (at least 1), against 0.8 of the loop period.
                    let ms = ((us as f64 / 1000.0).floor() as u32).max(1);
                    if ms.saturating_mul(800) < ARDUPILOT_LOOP_PERIOD_US {
                        self.text(
                            MavSeverity::MAV_SEVERITY_INFO,
                            &format!(
                                "Requested rate for message ID {msg} too fast. Increase SCHED_LOOP_RATE"
                            ),
                        );
                        return Some(MavResult::MAV_RESULT_DENIED);
                    }
                }
                let default_period = match self.autopilot {
                    Autopilot::ArdupilotRover => ARDUPILOT_STREAM_PERIOD,
                    Autopilot::Px4 => PX4_MODE_STREAM_PERIODS[i],
                    _ => DEFAULT_STREAM_PERIOD,
                };
                self.intervals[i] = if us == -1.0 {
                    None
                } else if us == 0.0 {
                    Some(self.steps(default_period))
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
                match stream_index(msg) {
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
    /// (ATTITUDE), EXTRA2 (VFR_HUD); rate [Hz], 0 or stop: off. PX4 ignores it (measured: no
    /// rate changed).
    pub fn request_data_stream(&mut self, stream: MavDataStream, rate_hz: u16, start: bool) {
        if self.autopilot == Autopilot::Px4 {
            return;
        }
        let ids: &[u32] = match stream {
            MavDataStream::MAV_DATA_STREAM_ALL => &[32, 30, 33, 24, 74, 1],
            MavDataStream::MAV_DATA_STREAM_EXTENDED_STATUS => &[1, 24],
            MavDataStream::MAV_DATA_STREAM_POSITION => &[33, 32],
            MavDataStream::MAV_DATA_STREAM_EXTRA1 => &[30],
            MavDataStream::MAV_DATA_STREAM_EXTRA2 => &[74],
            _ => &[],
        };
        let interval = (start && rate_hz > 0).then(|| self.steps(1.0 / f64::from(rate_hz)));
        for i in ids.iter().filter_map(|id| stream_index(*id)) {
            self.intervals[i] = interval;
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
    fn stock_estimators_wander_as_measured_and_the_same_each_time() {
        let (sigma, tau) = ARDUPILOT_YAW_WANDER;
        let step = 0.01;
        let mut p = StockProfile::new(Autopilot::ArdupilotRover, step).unwrap();
        p.seed(2);
        let n = 400_000; // 4000 s, 4000 correlation times
        let xs: Vec<f64> = (0..n)
            .map(|k| p.estimator(k as f64 * step).heading_offset - ARDUPILOT_YAW_OFFSET)
            .collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.1 * sigma, "mean {mean}");
        assert!((var.sqrt() / sigma - 1.0).abs() < 0.05, "sd {}", var.sqrt());
        // Correlated over tau: the autocorrelation at tau is 1/e.
        let lag = (tau / step).round() as usize;
        let cov = (0..n - lag)
            .map(|k| (xs[k] - mean) * (xs[k + lag] - mean))
            .sum::<f64>()
            / (n - lag) as f64;
        assert!((cov / var - (-1f64).exp()).abs() < 0.05, "{}", cov / var);
        // Seeded: the same each time, another vehicle's differs.
        let again = |seed: u64| {
            let mut p = StockProfile::new(Autopilot::ArdupilotRover, step).unwrap();
            p.seed(seed);
            (0..100)
                .map(|k| p.estimator(k as f64 * step).heading_offset)
                .collect::<Vec<_>>()
        };
        assert_eq!(
            again(2),
            xs[..100]
                .iter()
                .map(|x| x + ARDUPILOT_YAW_OFFSET)
                .collect::<Vec<_>>()
        );
        assert_ne!(again(2), again(3));
        let e = p.estimator(n as f64 * step);
        assert_eq!(e.speed_scale, ARDUPILOT_SPEED_SCALE);
        assert_eq!(e.velocity_offset, e.heading_offset);
        // PX4: its heading about its own bias, with its own wander (seeded or not); its
        // velocity as it is.
        let (sigma, _) = PX4_YAW_WANDER;
        let mut px4 = StockProfile::new(Autopilot::Px4, step).unwrap();
        let hs: Vec<Estimator> = (0..n).map(|k| px4.estimator(k as f64 * step)).collect();
        let mean = hs.iter().map(|e| e.heading_offset).sum::<f64>() / n as f64;
        let sd = (hs
            .iter()
            .map(|e| (e.heading_offset - mean).powi(2))
            .sum::<f64>()
            / n as f64)
            .sqrt();
        assert!((mean - PX4_YAW_BIAS).abs() < 0.1 * sigma, "mean {mean}");
        assert!((sd / sigma - 1.0).abs() < 0.05, "sd {sd}");
        assert!(hs
            .iter()
            .all(|e| e.velocity_offset == 0.0 && e.speed_scale == 1.0));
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
