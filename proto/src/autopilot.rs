//! Which autopilot a vehicle runs, and the numbers its MAVLink interface uses: the mode
//! numbers in HEARTBEAT `custom_mode` and `MAV_CMD_DO_SET_MODE`, and the `type_mask` its
//! guided interface honours. The ground station commands each follower in its own autopilot's
//! terms; `vehicle-sim` can behave as each of them.
//!
//! Sources (see docs/protocol.md for the full list):
//! - ArduPilot Rover modes: `Rover/mode.h` (`enum class Number`: MANUAL 0, ... HOLD 4, ...
//!   GUIDED 15).
//! - ArduPilot Rover `SET_POSITION_TARGET_LOCAL_NED`: `Rover/GCS_Mavlink.cpp`
//!   (`handle_set_position_target_local_ned`): a target whose acceleration is not ignored is
//!   refused; a position target is taken alone (velocity then ignored); a velocity target is
//!   turned into heading and speed.
//! - PX4 modes: `src/modules/commander/px4_custom_mode.h` (`custom_mode` = main mode in bits
//!   16-23, sub mode in bits 24-31; MANUAL 1, AUTO 4 with LOITER 3, OFFBOARD 6).

use serde::{Deserialize, Serialize};

/// The autopilot a vehicle runs.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default, Serialize, Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum Autopilot {
    /// Our `vehicle-sim`: setpoints with a time of validity, the super-twisting controller.
    #[default]
    Formation,
    /// A stock ArduPilot Rover, driven in GUIDED.
    ArdupilotRover,
    /// A stock PX4 rover, driven in Offboard.
    Px4,
}

crate::named!(Autopilot, UnknownAutopilot, "autopilot", [
    Formation => "formation",
    ArdupilotRover => "ardupilot-rover",
    Px4 => "px4",
]);

/// ArduPilot Rover's numbers (`Rover/mode.h`).
pub mod ardupilot_rover {
    /// MANUAL: the pilot drives (what a takeover on the RC switch usually selects).
    pub const MANUAL: u32 = 0;
    /// HOLD: stops and stays.
    pub const HOLD: u32 = 4;
    /// GUIDED: follows SET_POSITION_TARGET_* from a ground station.
    pub const GUIDED: u32 = 15;
    /// AUTO: drives its mission.
    pub const AUTO: u32 = 10;
    /// RTL: drives back home.
    pub const RTL: u32 = 11;
    /// SMART_RTL: drives back home along its path.
    pub const SMART_RTL: u32 = 12;
    /// INITIALISING: the firmware is still booting (its heartbeat says so for the first 2 s
    /// or so); a mode set now is replaced by `INITIAL_MODE` (MANUAL by default) once booted.
    pub const INITIALISING: u32 = 16;

    /// `type_mask` of a velocity-only target (position, acceleration, yaw and yaw rate
    /// ignored: 0x0DC7), the form Rover's GUIDED turns into a heading and a speed.
    pub const VELOCITY_TYPE_MASK: u16 = 0x0DC7;

    /// `type_mask` of a velocity and yaw-rate target (position, acceleration and yaw ignored:
    /// 0x05C7), the form Rover's GUIDED takes as a turn rate and a speed: the speed is the
    /// velocity's length, its sign `vx`'s (negative: backwards).
    pub const TURN_RATE_TYPE_MASK: u16 = 0x05C7;
}

/// PX4's numbers (`px4_custom_mode.h`).
pub mod px4 {
    /// Main mode MANUAL.
    pub const MAIN_MANUAL: u8 = 1;
    /// Main mode AUTO.
    pub const MAIN_AUTO: u8 = 4;
    /// Main mode OFFBOARD.
    pub const MAIN_OFFBOARD: u8 = 6;
    /// AUTO's sub mode LOITER (QGroundControl's "Hold").
    pub const SUB_AUTO_LOITER: u8 = 3;
    /// AUTO's sub mode RTL (Return).
    pub const SUB_AUTO_RTL: u8 = 5;

    /// HEARTBEAT `custom_mode` of a main and sub mode.
    pub fn custom_mode(main: u8, sub: u8) -> u32 {
        (u32::from(main) << 16) | (u32::from(sub) << 24)
    }

    /// The main and sub mode of a HEARTBEAT `custom_mode`.
    pub fn split(custom_mode: u32) -> (u8, u8) {
        (
            ((custom_mode >> 16) & 0xFF) as u8,
            ((custom_mode >> 24) & 0xFF) as u8,
        )
    }

    /// `type_mask` of a position target with velocity and acceleration feed-forward, yaw
    /// and yaw rate ignored (0x0C00).
    pub const POS_VEL_ACC_TYPE_MASK: u16 = 0x0C00;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_is_refused_with_the_list() {
        for a in Autopilot::ALL {
            assert_eq!(a.name().parse::<Autopilot>().unwrap(), a);
        }
        let e = "ardupilot".parse::<Autopilot>().unwrap_err();
        assert!(e.to_string().contains("ardupilot-rover, px4"), "{e}");
    }

    #[test]
    fn px4_modes_pack_as_px4_custom_mode_does() {
        // OFFBOARD: main 6 in bits 16-23.
        assert_eq!(px4::custom_mode(px4::MAIN_OFFBOARD, 0), 0x0006_0000);
        // AUTO.LOITER: main 4, sub 3.
        let hold = px4::custom_mode(px4::MAIN_AUTO, px4::SUB_AUTO_LOITER);
        assert_eq!(hold, 0x0304_0000);
        assert_eq!(px4::split(hold), (4, 3));
    }
}
