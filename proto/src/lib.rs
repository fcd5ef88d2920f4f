//! The formation manager's wire layer: MAVLink framing, the message contract
//! shared by the ground station and the vehicles, transports and telemetry
//! logs. The link emulator that puts a delay between them builds on this
//! crate and lives in its own (`link-emu`).
//!
//! Pure cores (`address`, `frame`, `contract`, `rover`, `route`, `tlog`, `signing`)
//! hold all the logic and never touch a clock or a socket; `transport` is the
//! thin I/O shell around them, and `clock` is the one place that reads the
//! wall clock, for the shells.

pub mod address;
pub mod autopilot;
pub mod clock;
pub mod contract;
pub mod frame;
pub mod names;
pub mod route;
pub mod rover;
pub mod signing;
pub mod tlog;
#[cfg(feature = "transport")]
pub mod transport;

/// The MAVLink dialect every part of the system speaks.
pub use mavlink::dialects::common as dialect;
pub use mavlink::dialects::common::MavMessage;
/// Every message's id and name (`ATTITUDE_DATA::ID`), for matching raw frames.
pub use mavlink::MessageData;

/// Messages the unit tests of several modules build.
#[cfg(test)]
mod test_util {
    use crate::MavMessage;
    use mavlink::dialects::common::{MavAutopilot, MavModeFlag, MavState, MavType, HEARTBEAT_DATA};

    /// A ground station's HEARTBEAT.
    pub(crate) fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }
}
