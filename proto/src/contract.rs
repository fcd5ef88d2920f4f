//! The wire contract between the ground station and the vehicles, written
//! once and used by both: plain structs in SI units and their mapping to and
//! from common-dialect MAVLink messages.
//!
//! Geometry is planar: x maps to NED x (north), y to NED y (east), z is 0.
//! A heading measured from x toward y is therefore the NED yaw. Values travel
//! as f32, so they come back with f32 precision.

use std::collections::HashMap;
use std::time::Duration;

use crate::autopilot::{ardupilot_rover, px4, Autopilot};

use mavlink::dialects::common::{
    MavAutopilot, MavFrame, MavMessage, MavModeFlag, MavState, MavType, PositionTargetTypemask,
    ATTITUDE_DATA, DEBUG_VECT_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA,
    POSITION_TARGET_LOCAL_NED_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA, SYSTEM_TIME_DATA,
    TIMESYNC_DATA,
};

/// System id the ground station uses unless configured otherwise.
pub const GCS_SYSTEM_ID: u8 = 255;
/// Component id the ground station sends from (MAV_COMP_ID_MISSIONPLANNER).
pub const GCS_COMPONENT_ID: u8 = 190;
/// Component id of a vehicle's controller (MAV_COMP_ID_AUTOPILOT1).
pub const VEHICLE_COMPONENT_ID: u8 = 1;
/// Rate at which the ground station sends target setpoints.
pub const TARGET_RATE_HZ: f64 = 50.0;
/// Rate at which vehicles send telemetry.
pub const TELEMETRY_RATE_HZ: f64 = 50.0;
/// Rate of heartbeats, both ways.
pub const HEARTBEAT_RATE_HZ: f64 = 1.0;
/// MAVLink protocol version carried in heartbeats.
pub const MAVLINK_VERSION: u8 = 3;
/// Name of the DEBUG_VECT that carries the sliding variable.
pub const SLIDING_DEBUG_NAME: &str = "sta_s";

/// Why a message does not fit the contract.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ContractError {
    /// The message is of another type than the decoder handles.
    #[error("expected {expected}, got {got}")]
    WrongMessage {
        /// The message the decoder handles.
        expected: &'static str,
        /// The message it was given.
        got: &'static str,
    },
    /// The message uses another coordinate frame than MAV_FRAME_LOCAL_NED.
    #[error("coordinate frame {0} is not MAV_FRAME_LOCAL_NED")]
    WrongFrame(String),
    /// A value is NaN or infinite.
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    /// A heartbeat's custom_mode is not one of the vehicle modes.
    #[error("custom_mode {0} is not a vehicle mode (4 HOLD, 15 FORMATION)")]
    UnknownMode(u32),
    /// A heartbeat from something that is neither a ground station nor a
    /// formation vehicle.
    #[error("heartbeat from MAV_TYPE {0}, neither GCS nor GROUND_ROVER")]
    UnknownSender(String),
}

fn wrong(expected: &'static str, got: &MavMessage) -> ContractError {
    use mavlink::Message;
    ContractError::WrongMessage {
        expected,
        got: got.message_name(),
    }
}

fn finite(what: &'static str, vals: &[f32]) -> Result<(), ContractError> {
    if vals.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(ContractError::NonFinite(what))
    }
}

fn check_frame(frame: MavFrame) -> Result<(), ContractError> {
    if frame == MavFrame::MAV_FRAME_LOCAL_NED {
        Ok(())
    } else {
        Err(ContractError::WrongFrame(format!("{frame:?}")))
    }
}

/// Setpoint type mask: position and velocity used; acceleration, yaw and
/// yaw rate ignored (0x0DC0 = 3520).
pub fn setpoint_type_mask() -> PositionTargetTypemask {
    PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
}

/// Reported-target type mask: position, velocity and acceleration (Omega)
/// meaningful; yaw and yaw rate ignored (0x0C00 = 3072).
pub fn reported_target_type_mask() -> PositionTargetTypemask {
    PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
}

/// Where the ground station wants a vehicle's hand point: ground station to
/// vehicle as SET_POSITION_TARGET_LOCAL_NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetSetpoint {
    /// Ground-station time (ms) at which position and velocity hold.
    pub time_of_validity_ms: u32,
    /// The vehicle addressed.
    pub target_system: u8,
    /// Target position [m], (x north, y east).
    pub position: [f64; 2],
    /// Target velocity [m/s].
    pub velocity: [f64; 2],
}

impl TargetSetpoint {
    /// As SET_POSITION_TARGET_LOCAL_NED (time_boot_ms = time of validity,
    /// target_component 1).
    pub fn encode(&self) -> MavMessage {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: self.time_of_validity_ms,
            x: self.position[0] as f32,
            y: self.position[1] as f32,
            vx: self.velocity[0] as f32,
            vy: self.velocity[1] as f32,
            type_mask: setpoint_type_mask(),
            target_system: self.target_system,
            target_component: VEHICLE_COMPONENT_ID,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        })
    }

    /// From SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED.
    pub fn decode(msg: &MavMessage) -> Result<Self, ContractError> {
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = msg else {
            return Err(wrong("SET_POSITION_TARGET_LOCAL_NED", msg));
        };
        check_frame(d.coordinate_frame)?;
        finite("SET_POSITION_TARGET_LOCAL_NED", &[d.x, d.y, d.vx, d.vy])?;
        Ok(TargetSetpoint {
            time_of_validity_ms: d.time_boot_ms,
            target_system: d.target_system,
            position: [d.x as f64, d.y as f64],
            velocity: [d.vx as f64, d.vy as f64],
        })
    }
}

/// What a vehicle's controller is doing at the moment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum VehicleMode {
    /// Following fresh setpoints.
    Tracking,
    /// Setpoints are late; extrapolating the last one.
    Coasting,
    /// No usable setpoint, commanded HOLD or disarmed: holding position (braked when disarmed).
    Holding,
}

/// The mode a vehicle was commanded into (MAV_CMD_DO_SET_MODE's custom mode). The numbers are
/// ArduPilot Rover's for the same behaviour, so MAVProxy, Mission Planner and QGroundControl
/// show them by name: HOLD is 4 and FORMATION is GUIDED's 15 (it follows the ground station's
/// setpoints).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FlightMode {
    /// custom_mode 4: hold position, ignore setpoints.
    Hold,
    /// custom_mode 15: follow the ground station's setpoints (coasting, then holding, when
    /// they stop: failsafes it leaves by itself when they resume).
    Formation,
}

/// custom_mode of [`FlightMode::Hold`] (ArduPilot Rover HOLD).
pub const CUSTOM_MODE_HOLD: u32 = 4;
/// custom_mode of [`FlightMode::Formation`] (ArduPilot Rover GUIDED).
pub const CUSTOM_MODE_FORMATION: u32 = 15;

impl FlightMode {
    /// The custom_mode value.
    pub fn custom_mode(self) -> u32 {
        match self {
            FlightMode::Hold => CUSTOM_MODE_HOLD,
            FlightMode::Formation => CUSTOM_MODE_FORMATION,
        }
    }

    /// From a custom_mode value.
    pub fn from_custom_mode(v: u32) -> Result<Self, ContractError> {
        match v {
            CUSTOM_MODE_HOLD => Ok(FlightMode::Hold),
            CUSTOM_MODE_FORMATION => Ok(FlightMode::Formation),
            other => Err(ContractError::UnknownMode(other)),
        }
    }

    /// Its name, as tools show it.
    pub fn name(self) -> &'static str {
        match self {
            FlightMode::Hold => "HOLD",
            FlightMode::Formation => "FORMATION",
        }
    }
}

/// Everything a vehicle's heartbeat says about it.
///
/// On the wire: `base_mode` carries CUSTOM_MODE_ENABLED and, when armed, SAFETY_ARMED;
/// `custom_mode` the commanded mode, except that a vehicle in FORMATION holding for want of
/// setpoints (a failsafe) reports HOLD, as ArduPilot does on a failsafe; `system_status` is
/// STANDBY when disarmed, CRITICAL during a failsafe (coasting, or holding in FORMATION),
/// ACTIVE otherwise.
///
/// | state                         | custom_mode | system_status |
/// |-------------------------------|-------------|---------------|
/// | FORMATION, armed, tracking    | 15          | ACTIVE        |
/// | FORMATION, armed, coasting    | 15          | CRITICAL      |
/// | FORMATION, armed, holding     | 4           | CRITICAL      |
/// | FORMATION, disarmed           | 15          | STANDBY       |
/// | HOLD, armed                   | 4           | ACTIVE        |
/// | HOLD, disarmed                | 4           | STANDBY       |
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct VehicleStatus {
    /// The commanded mode.
    pub mode: FlightMode,
    /// Whether it is armed (a disarmed vehicle does not move).
    pub armed: bool,
    /// What its controller does.
    pub state: VehicleMode,
}

impl VehicleStatus {
    /// Armed, in FORMATION, in the given state: what the paper's vehicles are.
    pub fn formation(state: VehicleMode) -> Self {
        Self {
            mode: FlightMode::Formation,
            armed: true,
            state,
        }
    }

    /// The state implied by mode and arming, the controller's state where they leave it
    /// open: a disarmed or HOLD vehicle is always holding.
    pub fn new(mode: FlightMode, armed: bool, state: VehicleMode) -> Self {
        let state = if armed && mode == FlightMode::Formation {
            state
        } else {
            VehicleMode::Holding
        };
        Self { mode, armed, state }
    }

    /// One word for status tables and event logs: `disarmed`, `hold` (commanded), or in
    /// FORMATION what the controller does (`tracking`, `coasting`, `holding`).
    pub fn label(self) -> &'static str {
        match (self.armed, self.mode, self.state) {
            (false, _, _) => "disarmed",
            (true, FlightMode::Hold, _) => "hold",
            (true, FlightMode::Formation, VehicleMode::Tracking) => "tracking",
            (true, FlightMode::Formation, VehicleMode::Coasting) => "coasting",
            (true, FlightMode::Formation, VehicleMode::Holding) => "holding",
        }
    }

    /// (custom_mode, system_status) as in the table above.
    fn wire(self) -> (u32, MavState) {
        match (self.armed, self.mode, self.state) {
            (false, mode, _) => (mode.custom_mode(), MavState::MAV_STATE_STANDBY),
            (true, FlightMode::Hold, _) => (CUSTOM_MODE_HOLD, MavState::MAV_STATE_ACTIVE),
            (true, FlightMode::Formation, VehicleMode::Tracking) => {
                (CUSTOM_MODE_FORMATION, MavState::MAV_STATE_ACTIVE)
            }
            (true, FlightMode::Formation, VehicleMode::Coasting) => {
                (CUSTOM_MODE_FORMATION, MavState::MAV_STATE_CRITICAL)
            }
            (true, FlightMode::Formation, VehicleMode::Holding) => {
                (CUSTOM_MODE_HOLD, MavState::MAV_STATE_CRITICAL)
            }
        }
    }

    fn from_wire(armed: bool, custom_mode: u32, status: MavState) -> Result<Self, ContractError> {
        let mode = FlightMode::from_custom_mode(custom_mode)?;
        let failsafe = armed && status == MavState::MAV_STATE_CRITICAL;
        Ok(match (mode, failsafe) {
            (FlightMode::Formation, true) => Self::formation(VehicleMode::Coasting),
            (FlightMode::Hold, true) => Self::formation(VehicleMode::Holding),
            (FlightMode::Formation, false) => {
                Self::new(FlightMode::Formation, armed, VehicleMode::Tracking)
            }
            (FlightMode::Hold, false) => Self::new(FlightMode::Hold, armed, VehicleMode::Holding),
        })
    }
}

/// What a stock autopilot's heartbeat says: its autopilot, its mode number as that autopilot
/// numbers it (any mode: a pilot may select one the ground station never asks for) and whether
/// it is armed. ArduPilot Rover's `custom_mode` is its mode number (`Rover/mode.h`); PX4's packs
/// the main mode in bits 16-23 and the sub mode in bits 24-31 (`px4_custom_mode.h`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct StockStatus {
    /// ArduPilot Rover or PX4 (never [`Autopilot::Formation`]: ours decode as
    /// [`Heartbeat::Vehicle`]).
    pub autopilot: Autopilot,
    /// HEARTBEAT `custom_mode`.
    pub custom_mode: u32,
    /// `base_mode` has SAFETY_ARMED.
    pub armed: bool,
}

impl StockStatus {
    /// In the mode the ground station drives it in: ArduPilot GUIDED, PX4 OFFBOARD.
    pub fn following(self) -> bool {
        match self.autopilot {
            Autopilot::ArdupilotRover => self.custom_mode == ardupilot_rover::GUIDED,
            Autopilot::Px4 => px4::split(self.custom_mode).0 == px4::MAIN_OFFBOARD,
            Autopilot::Formation => false,
        }
    }

    /// Still booting (ArduPilot's INITIALISING): a mode it is put in now does not stick.
    pub fn initialising(self) -> bool {
        self.autopilot == Autopilot::ArdupilotRover
            && self.custom_mode == ardupilot_rover::INITIALISING
    }

    /// In the mode the ground station parks it in: ArduPilot HOLD, PX4 AUTO.LOITER.
    pub fn holding(self) -> bool {
        match self.autopilot {
            Autopilot::ArdupilotRover => self.custom_mode == ardupilot_rover::HOLD,
            Autopilot::Px4 => {
                px4::split(self.custom_mode) == (px4::MAIN_AUTO, px4::SUB_AUTO_LOITER)
            }
            Autopilot::Formation => false,
        }
    }

    /// The mode's name as that autopilot's tools show it (`GUIDED`, `MANUAL`, `OFFBOARD`,
    /// `AUTO.LOITER`, ...), or its number.
    pub fn mode_name(self) -> String {
        match self.autopilot {
            Autopilot::ArdupilotRover => match self.custom_mode {
                ardupilot_rover::MANUAL => "MANUAL".into(),
                ardupilot_rover::HOLD => "HOLD".into(),
                ardupilot_rover::GUIDED => "GUIDED".into(),
                ardupilot_rover::AUTO => "AUTO".into(),
                ardupilot_rover::RTL => "RTL".into(),
                ardupilot_rover::SMART_RTL => "SMART_RTL".into(),
                ardupilot_rover::INITIALISING => "INITIALISING".into(),
                other => format!("mode {other}"),
            },
            Autopilot::Px4 => match px4::split(self.custom_mode) {
                (px4::MAIN_MANUAL, _) => "MANUAL".into(),
                (px4::MAIN_OFFBOARD, _) => "OFFBOARD".into(),
                (px4::MAIN_AUTO, px4::SUB_AUTO_LOITER) => "AUTO.LOITER".into(),
                (px4::MAIN_AUTO, px4::SUB_AUTO_RTL) => "AUTO.RTL".into(),
                (main, sub) => format!("mode {main}.{sub}"),
            },
            Autopilot::Formation => format!("mode {}", self.custom_mode),
        }
    }

    /// `autopilot MODE armed|disarmed`, for status tables and event logs.
    pub fn label(self) -> String {
        format!(
            "{} {} {}",
            self.autopilot,
            self.mode_name(),
            if self.armed { "armed" } else { "disarmed" }
        )
    }
}

/// Who a heartbeat comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Heartbeat {
    /// A ground station (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID).
    Gcs,
    /// A formation vehicle (MAV_TYPE_GROUND_ROVER, MAV_AUTOPILOT_GENERIC) and its status.
    Vehicle(VehicleStatus),
    /// A stock ArduPilot Rover or PX4 rover (MAV_TYPE_GROUND_ROVER or SURFACE_BOAT,
    /// MAV_AUTOPILOT_ARDUPILOTMEGA or MAV_AUTOPILOT_PX4), in any mode.
    Stock(StockStatus),
}

impl Heartbeat {
    /// As HEARTBEAT (a ground station's with system_status MAV_STATE_ACTIVE).
    pub fn encode(&self) -> MavMessage {
        // A rover's: custom mode enabled, and armed when it is.
        let rover = |autopilot, armed, custom_mode, system_status| {
            let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
            base_mode.set(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED, armed);
            (
                MavType::MAV_TYPE_GROUND_ROVER,
                autopilot,
                base_mode,
                custom_mode,
                system_status,
            )
        };
        let (mavtype, autopilot, base_mode, custom_mode, system_status) = match self {
            Heartbeat::Gcs => (
                MavType::MAV_TYPE_GCS,
                MavAutopilot::MAV_AUTOPILOT_INVALID,
                MavModeFlag::empty(),
                0,
                MavState::MAV_STATE_ACTIVE,
            ),
            Heartbeat::Vehicle(status) => {
                let (custom_mode, system_status) = status.wire();
                let autopilot = MavAutopilot::MAV_AUTOPILOT_GENERIC;
                rover(autopilot, status.armed, custom_mode, system_status)
            }
            Heartbeat::Stock(s) => {
                let autopilot = match s.autopilot {
                    Autopilot::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
                    _ => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                };
                let system_status = if s.armed {
                    MavState::MAV_STATE_ACTIVE
                } else {
                    MavState::MAV_STATE_STANDBY
                };
                rover(autopilot, s.armed, s.custom_mode, system_status)
            }
        };
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavtype,
            autopilot,
            base_mode,
            system_status,
            mavlink_version: MAVLINK_VERSION,
        })
    }

    /// From HEARTBEAT; the sender kind comes from its MAV_TYPE, and for a rover from its
    /// MAV_AUTOPILOT: ArduPilot's and PX4's decode in any mode as [`Heartbeat::Stock`], the
    /// others as ours ([`Heartbeat::Vehicle`], whose modes are HOLD and FORMATION only).
    pub fn decode(msg: &MavMessage) -> Result<Self, ContractError> {
        let MavMessage::HEARTBEAT(d) = msg else {
            return Err(wrong("HEARTBEAT", msg));
        };
        let rover = matches!(
            d.mavtype,
            MavType::MAV_TYPE_GROUND_ROVER | MavType::MAV_TYPE_SURFACE_BOAT
        );
        let stock = match d.autopilot {
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Some(Autopilot::ArdupilotRover),
            MavAutopilot::MAV_AUTOPILOT_PX4 => Some(Autopilot::Px4),
            _ => None,
        };
        let armed = d
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        if let (true, Some(autopilot)) = (rover, stock) {
            return Ok(Heartbeat::Stock(StockStatus {
                autopilot,
                custom_mode: d.custom_mode,
                armed,
            }));
        }
        match d.mavtype {
            MavType::MAV_TYPE_GCS => Ok(Heartbeat::Gcs),
            MavType::MAV_TYPE_GROUND_ROVER => Ok(Heartbeat::Vehicle(VehicleStatus::from_wire(
                armed,
                d.custom_mode,
                d.system_status,
            )?)),
            other => Err(ContractError::UnknownSender(format!("{other:?}"))),
        }
    }
}

/// The ground station's clock against the wall clock, as SYSTEM_TIME (ground station to all,
/// with every heartbeat): `time_boot_ms` is its clock (the clock of setpoints' times of
/// validity) at the wall-clock instant `time_unix_usec`. Signed, it lets a vehicle whose wall
/// clock is synchronised (NTP, GPS) put each setpoint's time of validity on its own clock
/// without estimating anything from arrivals, which an attacker resending frames early could
/// shift; and a clock that went back is a ground station that started again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StationClock {
    /// Wall-clock time [µs since the Unix epoch].
    pub unix_micros: u64,
    /// The ground station's clock at that instant [ms].
    pub boot_ms: u32,
}

impl StationClock {
    /// The clock at station time `now` [s] and wall-clock `unix_micros`, rounded to the
    /// millisecond the message carries, with the wall time moved to match, so that
    /// [`StationClock::boot_unix_micros`] is exact.
    pub fn at(now: f64, unix_micros: u64) -> Self {
        let boot_ms = (now * 1e3).round().clamp(0.0, f64::from(u32::MAX)) as u32;
        let boot_unix = unix_micros.saturating_sub((now * 1e6).round().max(0.0) as u64);
        Self {
            unix_micros: boot_unix + u64::from(boot_ms) * 1000,
            boot_ms,
        }
    }

    /// The wall-clock time at which the ground station's clock read 0 [µs].
    pub fn boot_unix_micros(&self) -> i64 {
        self.unix_micros as i64 - i64::from(self.boot_ms) * 1000
    }

    /// As SYSTEM_TIME.
    pub fn encode(&self) -> MavMessage {
        MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
            time_unix_usec: self.unix_micros,
            time_boot_ms: self.boot_ms,
        })
    }

    /// From SYSTEM_TIME.
    pub fn decode(msg: &MavMessage) -> Result<Self, ContractError> {
        match msg {
            MavMessage::SYSTEM_TIME(d) => Ok(Self {
                unix_micros: d.time_unix_usec,
                boot_ms: d.time_boot_ms,
            }),
            other => Err(wrong("SYSTEM_TIME", other)),
        }
    }
}

/// A vehicle's state as reported to the ground station.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VehicleTelemetry {
    /// Vehicle time (ms since boot) at which the sample was taken.
    pub time_boot_ms: u32,
    /// Hand-point position [m].
    pub position: [f64; 2],
    /// Hand-point velocity [m/s].
    pub velocity: [f64; 2],
    /// Heading [rad] from x toward y (NED yaw).
    pub heading: f64,
    /// Turn rate [rad/s].
    pub turn_rate: f64,
    /// The target being tracked [m].
    pub target_position: [f64; 2],
    /// Its velocity [m/s].
    pub target_velocity: [f64; 2],
    /// Auxiliary input Omega [m/s^2].
    pub omega: [f64; 2],
    /// Sliding variable (s1, s2) [m/s].
    pub sliding: [f64; 2],
}

/// The four telemetry messages, in the order they are sent.
pub const TELEMETRY_MESSAGES: [&str; 4] = [
    "LOCAL_POSITION_NED",
    "ATTITUDE",
    "POSITION_TARGET_LOCAL_NED",
    "DEBUG_VECT",
];

impl VehicleTelemetry {
    /// As LOCAL_POSITION_NED, ATTITUDE, POSITION_TARGET_LOCAL_NED and
    /// DEBUG_VECT "sta_s", all stamped with `time_boot_ms`.
    pub fn encode(&self) -> Vec<MavMessage> {
        let t = self.time_boot_ms;
        vec![
            MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: t,
                x: self.position[0] as f32,
                y: self.position[1] as f32,
                vx: self.velocity[0] as f32,
                vy: self.velocity[1] as f32,
                ..Default::default()
            }),
            MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: t,
                yaw: self.heading as f32,
                yawspeed: self.turn_rate as f32,
                ..Default::default()
            }),
            MavMessage::POSITION_TARGET_LOCAL_NED(POSITION_TARGET_LOCAL_NED_DATA {
                time_boot_ms: t,
                x: self.target_position[0] as f32,
                y: self.target_position[1] as f32,
                vx: self.target_velocity[0] as f32,
                vy: self.target_velocity[1] as f32,
                afx: self.omega[0] as f32,
                afy: self.omega[1] as f32,
                type_mask: reported_target_type_mask(),
                coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                ..Default::default()
            }),
            MavMessage::DEBUG_VECT(DEBUG_VECT_DATA {
                // DEBUG_VECT has only a microsecond stamp; it is the same instant.
                time_usec: t as u64 * 1000,
                x: self.sliding[0] as f32,
                y: self.sliding[1] as f32,
                z: 0.0,
                name: SLIDING_DEBUG_NAME.into(),
            }),
        ]
    }
}

const ALL_PARTS: u8 = 0b1111;

/// The vehicle time (`time_boot_ms`) of `msg` if it is one of the four telemetry messages of
/// the contract (as [`TelemetryAssembler`] takes them), else `None`.
pub fn telemetry_time_ms(msg: &MavMessage) -> Option<u32> {
    part_of(msg, &mut VehicleTelemetry::default()).map(|(t, _)| t)
}

/// If `msg` is one of the four telemetry messages: writes its content into `tel` (leaving
/// `time_boot_ms` and the other messages' fields alone) and returns its time and its bit
/// among [`ALL_PARTS`].
fn part_of(msg: &MavMessage, tel: &mut VehicleTelemetry) -> Option<(u32, u8)> {
    let f = |v: f32| v as f64;
    match msg {
        MavMessage::LOCAL_POSITION_NED(d) => {
            finite("", &[d.x, d.y, d.vx, d.vy]).ok()?;
            tel.position = [f(d.x), f(d.y)];
            tel.velocity = [f(d.vx), f(d.vy)];
            Some((d.time_boot_ms, 1))
        }
        MavMessage::ATTITUDE(d) => {
            finite("", &[d.yaw, d.yawspeed]).ok()?;
            tel.heading = f(d.yaw);
            tel.turn_rate = f(d.yawspeed);
            Some((d.time_boot_ms, 2))
        }
        MavMessage::POSITION_TARGET_LOCAL_NED(d) => {
            check_frame(d.coordinate_frame).ok()?;
            finite("", &[d.x, d.y, d.vx, d.vy, d.afx, d.afy]).ok()?;
            tel.target_position = [f(d.x), f(d.y)];
            tel.target_velocity = [f(d.vx), f(d.vy)];
            tel.omega = [f(d.afx), f(d.afy)];
            Some((d.time_boot_ms, 4))
        }
        MavMessage::DEBUG_VECT(d) => {
            if d.name.to_str().ok()? != SLIDING_DEBUG_NAME {
                return None;
            }
            finite("", &[d.x, d.y]).ok()?;
            // Back from the microsecond stamp written by `encode`.
            let ms = u32::try_from(d.time_usec / 1000).ok()?;
            tel.sliding = [f(d.x), f(d.y)];
            Some((ms, 8))
        }
        _ => None,
    }
}

#[derive(Debug, Clone, Copy)]
struct Partial {
    telemetry: VehicleTelemetry,
    have: u8,
}

/// Merges the telemetry messages of each vehicle (by system id) into whole
/// `VehicleTelemetry` samples, keyed by time_boot_ms.
///
/// A sample is complete when all four messages with the same time_boot_ms
/// have arrived. A message with a newer time starts a new sample and drops an
/// incomplete older one; messages older than the sample being built are
/// ignored, so a late straggler never overwrites fresher data.
#[derive(Debug, Default)]
pub struct TelemetryAssembler {
    partial: HashMap<u8, Partial>,
    latest: HashMap<u8, VehicleTelemetry>,
}

impl TelemetryAssembler {
    /// An empty assembler.
    pub fn new() -> Self {
        Self::default()
    }

    /// Take in a message from `sysid`; returns the sample it completes, if any.
    /// Messages outside the telemetry contract are ignored.
    pub fn push(&mut self, sysid: u8, msg: &MavMessage) -> Option<VehicleTelemetry> {
        // The time first, to find the sample the content goes into.
        let t = telemetry_time_ms(msg)?;
        if self.latest.get(&sysid).is_some_and(|d| t <= d.time_boot_ms) {
            return None;
        }
        let fresh = Partial {
            telemetry: VehicleTelemetry {
                time_boot_ms: t,
                ..Default::default()
            },
            have: 0,
        };
        let entry = self.partial.entry(sysid).or_insert(fresh);
        if t < entry.telemetry.time_boot_ms {
            return None;
        }
        if t > entry.telemetry.time_boot_ms {
            *entry = fresh;
        }
        let (_, bit) = part_of(msg, &mut entry.telemetry)?;
        entry.have |= bit;
        if entry.have != ALL_PARTS {
            return None;
        }
        let done = entry.telemetry;
        self.partial.remove(&sysid);
        self.latest.insert(sysid, done);
        Some(done)
    }

    /// Drops everything known of `sysid`, for a vehicle that restarted (its clock starts
    /// again, so its new samples would look older than the old ones).
    pub fn forget(&mut self, sysid: u8) {
        self.partial.remove(&sysid);
        self.latest.remove(&sysid);
    }

    /// The newest complete sample of `sysid`.
    pub fn latest(&self, sysid: u8) -> Option<&VehicleTelemetry> {
        self.latest.get(&sysid)
    }
}

/// TIMESYNC request from the ground station: tc1 = 0, ts1 = its time [ns].
pub fn timesync_request(now_ns: i64) -> MavMessage {
    MavMessage::TIMESYNC(TIMESYNC_DATA {
        tc1: 0,
        ts1: now_ns,
        ..Default::default()
    })
}

/// The vehicle's answer to a TIMESYNC request: tc1 = its own time [ns], ts1
/// echoed. `None` when `msg` is not a request (tc1 != 0), so the vehicle never
/// answers an answer.
pub fn timesync_reply(msg: &MavMessage, now_ns: i64) -> Option<MavMessage> {
    match msg {
        MavMessage::TIMESYNC(d) if d.tc1 == 0 => Some(MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: now_ns,
            ts1: d.ts1,
            ..Default::default()
        })),
        _ => None,
    }
}

/// Round-trip delay from a TIMESYNC answer received at `now_ns` on the clock
/// that stamped the request. `None` for requests, and for answers from the
/// future (a clock reset or an answer to another station's request).
pub fn timesync_rtt(msg: &MavMessage, now_ns: i64) -> Option<Duration> {
    match msg {
        MavMessage::TIMESYNC(d) if d.tc1 != 0 => {
            let rtt = now_ns.checked_sub(d.ts1)?;
            u64::try_from(rtt).ok().map(Duration::from_nanos)
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: u32) -> VehicleTelemetry {
        VehicleTelemetry {
            time_boot_ms: t,
            position: [1.5, -2.25],
            velocity: [0.5, 0.125],
            heading: 0.75,
            turn_rate: -0.25,
            target_position: [3.0, 4.0],
            target_velocity: [-1.0, 2.0],
            omega: [0.0625, -0.5],
            sliding: [0.01171875, -0.0234375],
        }
    }

    #[test]
    fn setpoint_round_trip_and_fields() {
        let sp = TargetSetpoint {
            time_of_validity_ms: 123_456,
            target_system: 7,
            position: [10.5, -3.25],
            velocity: [1.0, 0.5],
        };
        let msg = sp.encode();
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = &msg else {
            panic!()
        };
        assert_eq!(d.type_mask.bits(), 0x0DC0);
        assert_eq!(d.target_component, 1);
        assert_eq!(d.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!(TargetSetpoint::decode(&msg), Ok(sp));
        // Also through the bytes, as the vehicle sees it.
        let bytes = crate::frame::encode_v2(&msg, GCS_SYSTEM_ID, GCS_COMPONENT_ID, 0);
        let back = crate::frame::RawFrame::parse(&bytes)
            .unwrap()
            .decode()
            .unwrap();
        assert_eq!(TargetSetpoint::decode(&back), Ok(sp));
        assert!(TargetSetpoint::decode(&timesync_request(1)).is_err());
    }

    #[test]
    fn heartbeats_round_trip() {
        use FlightMode::*;
        use VehicleMode::*;
        let mut all = vec![Heartbeat::Gcs];
        for mode in [Hold, Formation] {
            for armed in [false, true] {
                for state in [Tracking, Coasting, Holding] {
                    all.push(Heartbeat::Vehicle(VehicleStatus::new(mode, armed, state)));
                }
            }
        }
        for hb in all {
            assert_eq!(Heartbeat::decode(&hb.encode()), Ok(hb), "{hb:?}");
        }
        let wire = |status: VehicleStatus| {
            let MavMessage::HEARTBEAT(d) = Heartbeat::Vehicle(status).encode() else {
                panic!()
            };
            (d.custom_mode, d.system_status, d.base_mode.bits())
        };
        use MavState::*;
        assert_eq!(
            wire(VehicleStatus::formation(Tracking)),
            (15, MAV_STATE_ACTIVE, 1 | 128)
        );
        assert_eq!(
            wire(VehicleStatus::formation(Coasting)),
            (15, MAV_STATE_CRITICAL, 129)
        );
        assert_eq!(
            wire(VehicleStatus::formation(Holding)),
            (4, MAV_STATE_CRITICAL, 129)
        );
        assert_eq!(
            wire(VehicleStatus::new(Formation, false, Tracking)),
            (15, MAV_STATE_STANDBY, 1)
        );
        assert_eq!(
            wire(VehicleStatus::new(Hold, true, Tracking)),
            (4, MAV_STATE_ACTIVE, 129)
        );
        assert_eq!(
            FlightMode::from_custom_mode(3),
            Err(ContractError::UnknownMode(3))
        );
    }

    #[test]
    fn stock_heartbeats_decode_in_any_mode_and_ours_stay_as_they_were() {
        use crate::autopilot::{ardupilot_rover as ap, px4};
        let hb = |autopilot, custom_mode, base_mode: u8| {
            MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode,
                mavtype: MavType::MAV_TYPE_GROUND_ROVER,
                autopilot,
                base_mode: MavModeFlag::from_bits_truncate(base_mode),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: MAVLINK_VERSION,
            })
        };
        let ardu = MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA;
        // MANUAL (0) and any other Rover mode: not an error.
        for mode in [ap::MANUAL, 1, 3, ap::HOLD, 10, 11, ap::GUIDED] {
            let Ok(Heartbeat::Stock(s)) = Heartbeat::decode(&hb(ardu, mode, 1 | 128)) else {
                panic!("mode {mode}")
            };
            assert_eq!(
                (s.autopilot, s.custom_mode, s.armed),
                (Autopilot::ArdupilotRover, mode, true)
            );
            assert_eq!(s.following(), mode == ap::GUIDED);
            assert_eq!(s.holding(), mode == ap::HOLD);
        }
        let manual = Heartbeat::decode(&hb(ardu, ap::MANUAL, 1)).unwrap();
        let Heartbeat::Stock(m) = manual else {
            panic!()
        };
        assert_eq!(m.label(), "ardupilot-rover MANUAL disarmed");
        let offboard = px4::custom_mode(px4::MAIN_OFFBOARD, 0);
        let loiter = px4::custom_mode(px4::MAIN_AUTO, px4::SUB_AUTO_LOITER);
        let p = |mode| match Heartbeat::decode(&hb(MavAutopilot::MAV_AUTOPILOT_PX4, mode, 129)) {
            Ok(Heartbeat::Stock(s)) => s,
            other => panic!("{other:?}"),
        };
        assert!(p(offboard).following() && !p(offboard).holding());
        assert!(p(loiter).holding() && !p(loiter).following());
        assert_eq!(p(loiter).mode_name(), "AUTO.LOITER");
        let rtl = px4::custom_mode(px4::MAIN_AUTO, px4::SUB_AUTO_RTL);
        assert_eq!(p(rtl).mode_name(), "AUTO.RTL");
        assert_eq!(
            p(px4::custom_mode(px4::MAIN_MANUAL, 0)).mode_name(),
            "MANUAL"
        );
        assert_eq!(p(px4::custom_mode(2, 0)).mode_name(), "mode 2.0");
        // Round trips.
        for s in [m, p(offboard), p(loiter)] {
            for armed in [false, true] {
                let s = StockStatus { armed, ..s };
                assert_eq!(
                    Heartbeat::decode(&Heartbeat::Stock(s).encode()),
                    Ok(Heartbeat::Stock(s))
                );
            }
        }
        // Ours (MAV_AUTOPILOT_GENERIC) keep their two modes; an unknown one is still an error.
        let ours = MavAutopilot::MAV_AUTOPILOT_GENERIC;
        assert_eq!(
            Heartbeat::decode(&hb(ours, ap::MANUAL, 1)),
            Err(ContractError::UnknownMode(0))
        );
        assert_eq!(
            Heartbeat::decode(&hb(ours, ap::GUIDED, 129)),
            Ok(Heartbeat::Vehicle(VehicleStatus::formation(
                VehicleMode::Tracking
            )))
        );
    }

    #[test]
    fn station_clock_maps_its_milliseconds_onto_the_wall_clock_exactly() {
        let c = StationClock::at(12.345_678, 1_800_000_000_000_000);
        assert_eq!(c.boot_ms, 12_346);
        assert_eq!(c.boot_unix_micros(), 1_800_000_000_000_000 - 12_345_678);
        assert_eq!(StationClock::decode(&c.encode()), Ok(c));
        assert!(StationClock::decode(&timesync_request(1)).is_err());
    }

    #[test]
    fn telemetry_is_sent_as_the_contract_lists_it() {
        use mavlink::Message;
        let names: Vec<_> = sample(20)
            .encode()
            .iter()
            .map(|m| m.message_name())
            .collect();
        assert_eq!(names, TELEMETRY_MESSAGES);
    }

    #[test]
    fn telemetry_assembles_in_any_order() {
        let mut a = TelemetryAssembler::new();
        let mut msgs = sample(20).encode();
        msgs.reverse();
        let mut out = None;
        for m in &msgs {
            assert!(out.is_none());
            out = a.push(4, m);
        }
        assert_eq!(out, Some(sample(20)));
        assert_eq!(a.latest(4), Some(&sample(20)));
        assert_eq!(a.latest(5), None);
    }

    #[test]
    fn telemetry_keeps_vehicles_apart_and_ignores_stale() {
        let mut a = TelemetryAssembler::new();
        let s1 = sample(40);
        let s2 = VehicleTelemetry {
            position: [9.0, 9.0],
            ..sample(40)
        };
        let m1 = s1.encode();
        let m2 = s2.encode();
        for i in 0..4 {
            a.push(1, &m1[i]);
            a.push(2, &m2[i]);
        }
        assert_eq!(a.latest(1), Some(&s1));
        assert_eq!(a.latest(2), Some(&s2));
        // A straggler from an older sample does not start a sample.
        for m in sample(20).encode() {
            assert_eq!(a.push(1, &m), None);
        }
        assert_eq!(a.latest(1), Some(&s1));
        // A newer sample replaces an incomplete one.
        let m60 = sample(60).encode();
        a.push(1, &m60[0]);
        let m80 = sample(80).encode();
        let done: Vec<_> = m80.iter().filter_map(|m| a.push(1, m)).collect();
        assert_eq!(done, vec![sample(80)]);
        assert_eq!(a.push(1, &m60[1]), None);
    }

    #[test]
    fn timesync_measures_round_trip() {
        let req = timesync_request(1_000_000);
        assert_eq!(timesync_rtt(&req, 5_000_000), None);
        let reply = timesync_reply(&req, 42).unwrap();
        assert_eq!(timesync_reply(&reply, 43), None);
        assert_eq!(
            timesync_rtt(&reply, 201_000_000),
            Some(Duration::from_millis(200))
        );
        assert_eq!(timesync_rtt(&reply, 0), None);
    }
}
