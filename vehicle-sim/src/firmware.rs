//! What the stock firmwares do, as measured on them (ArduPilot Rover's and PX4's SITL): their
//! loop and stream periods, their heading estimates' offsets and wander, their failsafe
//! parameters and timeouts. The stock profiles (`crate::stock`) follow these numbers.

use proto::dialect::MavParamType;

/// ArduPilot's scheduler loop on Rover (`SCHED_LOOP_RATE` 50 Hz): a SET_MESSAGE_INTERVAL whose
/// interval in whole milliseconds is below 0.8 of the loop period (under 25 ms) is DENIED,
/// "too fast" (`GCS_MAVLINK::set_message_interval`, `cap_message_interval`).
pub const ARDUPILOT_LOOP_PERIOD_US: u32 = 20_000;

/// How far clockwise of its direction of motion ArduPilot Rover's SITL (`rover-skid`) reports
/// its heading once its EKF3 is active [rad]: ATTITUDE's yaw, GLOBAL_POSITION_INT's `hdg` and
/// its velocity alike. Measured on the 10 m circle of `configs/rover-circle.toml` against the
/// chords of its own reported positions over 1 s: 0.0245-0.0249 rad on two rovers in two
/// runs, steady over 40 s (5 s means 0.021-0.028), the same on both.
pub const ARDUPILOT_YAW_OFFSET: f64 = 0.025;

/// How far ArduPilot Rover SITL's heading estimate wanders about [`ARDUPILOT_YAW_OFFSET`]
/// [rad, standard deviation], and how long the wander stays correlated [s]: its reported
/// heading (GLOBAL_POSITION_INT `hdg`) against the direction of its own positions over 2 s,
/// taken in 1 s means on the 10 m circle, varied by 3.9-4.0 mrad on two rovers (the velocity's
/// direction by 4.4-4.9), where the same measure of our profile, which has no wander, gives
/// 1.6 mrad (the positions' 1e-7 deg steps): 3.6-4.6 mrad of the firmware's own, correlated
/// over about a second. The profile draws a first-order Gauss-Markov process of these two
/// figures, the same for the heading and the velocity's direction, seeded by the system id.
pub const ARDUPILOT_YAW_WANDER: (f64, f64) = (0.004, 1.0);

/// What ArduPilot Rover's SITL reports of its speed over its true speed
/// ([`crate::stock_law::SITL_SPEED_ESTIMATE`]): through the station's prediction of where the
/// rover will be when a setpoint lands, this puts the rover a few millimetres ahead of its
/// slot.
pub const ARDUPILOT_SPEED_SCALE: f64 = crate::stock_law::SITL_SPEED_ESTIMATE;

/// Default interval of ArduPilot Rover SITL's streams on SERIAL0 [s]: 1 Hz (GLOBAL_POSITION_INT
/// and ATTITUDE measured).
pub const ARDUPILOT_STREAM_PERIOD: f64 = 1.0;

/// ArduPilot Rover's failsafe parameters for a lost ground station, with their defaults
/// (`Rover/Parameters.cpp`): `FS_GCS_ENABLE` 0 (off), `FS_GCS_TIMEOUT` 5 s without the ground
/// station's heartbeat, `FS_TIMEOUT` 1.5 s more before the action, `FS_ACTION` 2 (Hold).
pub const ARDUPILOT_FAILSAFE_PARAMS: [(&str, f64, MavParamType); 4] = [
    ("FS_GCS_ENABLE", 0.0, MavParamType::MAV_PARAM_TYPE_INT8),
    ("FS_GCS_TIMEOUT", 5.0, MavParamType::MAV_PARAM_TYPE_REAL32),
    ("FS_TIMEOUT", 1.5, MavParamType::MAV_PARAM_TYPE_REAL32),
    ("FS_ACTION", 2.0, MavParamType::MAV_PARAM_TYPE_INT8),
];

/// How far clockwise of its track PX4's SIH Ackermann rover (airframe 10045) puts its heading
/// while it follows [rad]: GLOBAL_POSITION_INT's `hdg` against the direction of its own
/// reported positions over 0.5 s, in 1 s means over the last 18 s of four runs on
/// `configs/px4-rover.toml` (two with the lead, two without): run means -0.255, -0.110,
/// +0.055, -0.223; their mean. The rover does not slip sideways at this speed (0.12 m/s^2 of
/// lateral acceleration on 500 N/rad of cornering stiffness: 5 mrad), so this is its
/// estimator's heading against the truth, and its law steers by it.
pub const PX4_YAW_BIAS: f64 = -0.133;

/// ... and how it wanders about that within a run [rad, standard deviation; s]: the 1 s means'
/// standard deviation was 0.130-0.183 rad in the four runs, their autocorrelation 0.69-0.83 at
/// 1 s and 0.23-0.61 at 2 s: a first-order Gauss-Markov process of 0.15 rad and 2 s.
pub const PX4_YAW_WANDER: (f64, f64) = (0.15, 2.0);

/// COM_OF_LOSS_T: PX4 leaves Offboard this long without setpoints [s] (default 1).
pub const PX4_OFFBOARD_LOSS: f64 = 1.0;

/// PX4's failsafe parameters for a lost Offboard link and data link, with their defaults
/// (`commander_params.c`, `navigator_params.c`) and the types PX4 sends them as:
/// `COM_OF_LOSS_T` 1 s, `COM_OBL_RC_ACT` 0 (Position mode, which without RC falls to
/// `NAV_RCL_ACT`), `NAV_RCL_ACT` 2 (Return), `NAV_DLL_ACT` 0 (none), `COM_DL_LOSS_T` 10 s.
/// Integers go bytewise (`MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE`): the float's bits
/// are the integer's.
pub const PX4_FAILSAFE_PARAMS: [(&str, f64, MavParamType); 5] = [
    (
        "COM_OF_LOSS_T",
        PX4_OFFBOARD_LOSS,
        MavParamType::MAV_PARAM_TYPE_REAL32,
    ),
    ("COM_OBL_RC_ACT", 0.0, MavParamType::MAV_PARAM_TYPE_INT32),
    ("NAV_RCL_ACT", 2.0, MavParamType::MAV_PARAM_TYPE_INT32),
    ("NAV_DLL_ACT", 0.0, MavParamType::MAV_PARAM_TYPE_INT32),
    ("COM_DL_LOSS_T", 10.0, MavParamType::MAV_PARAM_TYPE_INT32),
];

/// What PX4 does when Offboard is lost, from `COM_OBL_RC_ACT` (and, for the actions that need
/// an RC, which our profile never has, `NAV_RCL_ACT`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Px4LossAction {
    /// AUTO.LOITER.
    Hold,
    /// AUTO.RTL: back to where it booted, then disarmed once there.
    Return,
    /// Disarmed at once (Terminate, Disarm).
    Disarm,
}

impl Px4LossAction {
    /// `COM_OBL_RC_ACT` (0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold,
    /// 6 Terminate, 7 Disarm) with `NAV_RCL_ACT` (1 Hold, 2 Return, 3 Land, 5 Terminate,
    /// 6 Disarm) for the first three, no RC being there. A rover's Land is a stop: Hold.
    pub fn of(obl_rc_act: f64, nav_rcl_act: f64) -> Self {
        let rc = |a: f64| match a as i64 {
            2 => Px4LossAction::Return,
            5 | 6 => Px4LossAction::Disarm,
            _ => Px4LossAction::Hold,
        };
        match obl_rc_act as i64 {
            0..=2 => rc(nav_rcl_act),
            3 => Px4LossAction::Return,
            6 | 7 => Px4LossAction::Disarm,
            _ => Px4LossAction::Hold,
        }
    }
}

/// PX4's rover counts as landed in RTL within `NAV_ACC_RAD` of home [m] ...
pub const PX4_RTL_ARRIVED: f64 = 0.5;
/// ... for the land detector's hysteresis (0.5 s) and then `COM_DISARM_LAND` (2 s), when it
/// disarms [s].
pub const PX4_RTL_DISARM_AFTER: f64 = 2.5;
/// PX4 needs setpoints for this long before it enters Offboard [s].
pub const PX4_PRESTREAM: f64 = 1.0;
/// ... at more than 2 Hz: no gap longer than this [s].
pub const PX4_PRESTREAM_GAP: f64 = 0.5;
/// ArduPilot Rover GUIDED stops when a velocity (heading and speed) target is this old [s].
pub const ARDUPILOT_VELOCITY_TIMEOUT: f64 = 3.0;
/// Default interval of every published stream [s]: 4 Hz.
pub const DEFAULT_STREAM_PERIOD: f64 = 0.25;

/// PX4 SITL's streams on its ground-station link from boot [s], in the order of the published
/// streams (LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT, GPS_RAW_INT, VFR_HUD,
/// SYS_STATUS): `px4-rc.mavlink` sets the first three to 50 Hz on top of the Normal mode's
/// GPS_RAW_INT 5 Hz, VFR_HUD 4 Hz, SYS_STATUS 1 Hz (measured on the SIH rover: 49-50, 5, 4,
/// 1 Hz).
pub const PX4_STREAM_PERIODS: [f64; 6] = [0.02, 0.02, 0.02, 0.2, 0.25, 1.0];

/// What SET_MESSAGE_INTERVAL 0 (default) gives on PX4: the Normal mode's own rate
/// (`Mavlink::configure_streams_to_default`: LOCAL_POSITION_NED 1 Hz, ATTITUDE 15 Hz,
/// GLOBAL_POSITION_INT 5 Hz, GPS_RAW_INT 5 Hz, VFR_HUD 4 Hz, SYS_STATUS 1 Hz; ATTITUDE measured
/// at 14.4-14.8 Hz).
pub const PX4_MODE_STREAM_PERIODS: [f64; 6] = [1.0, 1.0 / 15.0, 0.2, 0.2, 0.25, 1.0];
