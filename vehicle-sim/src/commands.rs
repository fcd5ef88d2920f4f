//! The command protocol on the vehicle: what each COMMAND_LONG or COMMAND_INT that passed the
//! inbox ([`crate::inbox`]) does, and the result its one COMMAND_ACK carries. Pure: the
//! runtime comes in as an argument; [`crate::node::VehicleNode`] frames the acknowledgement
//! and sends it back to the sender. Stream commands (message intervals, requested messages)
//! belong to the telemetry streams and are handed to them before anything here is asked.
//!
//! | command | params | result |
//! | --- | --- | --- |
//! | 400 COMPONENT_ARM_DISARM | param1 1 arm, 0 disarm | ACCEPTED; any other param1 (NaN too) DENIED |
//! | 176 DO_SET_MODE | param1 with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1), param2 custom mode 4 (HOLD) or 15 (FORMATION) | ACCEPTED; other modes, a missing flag, NaN DENIED |
//! | anything else | | UNSUPPORTED |

use crate::runtime::VehicleRuntime;
use proto::contract::FlightMode;
use proto::dialect::{MavCmd, MavModeFlag, MavResult};
use serde::Serialize;

/// Commands answered, by the result of their acknowledgement, and SET_MODE messages.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct CommandCounters {
    /// Acknowledged MAV_RESULT_ACCEPTED.
    pub accepted: u64,
    /// Acknowledged MAV_RESULT_TEMPORARILY_REJECTED.
    pub temporarily_rejected: u64,
    /// Acknowledged MAV_RESULT_DENIED (invalid or non-finite parameters).
    pub denied: u64,
    /// Acknowledged MAV_RESULT_UNSUPPORTED (a command this vehicle does not carry out).
    pub unsupported: u64,
    /// Acknowledged MAV_RESULT_FAILED.
    pub failed: u64,
    /// Of the denied: because a parameter the command uses was NaN or infinite.
    pub non_finite: u64,
    /// SET_MODE messages obeyed.
    pub set_mode: u64,
    /// SET_MODE messages refused (no custom-mode flag, or a mode that does not exist).
    pub set_mode_refused: u64,
}

impl CommandCounters {
    /// Counts one acknowledgement.
    pub fn count(&mut self, result: MavResult) {
        match result {
            MavResult::MAV_RESULT_ACCEPTED => self.accepted += 1,
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED => self.temporarily_rejected += 1,
            MavResult::MAV_RESULT_DENIED => self.denied += 1,
            MavResult::MAV_RESULT_FAILED => self.failed += 1,
            // Nothing here answers anything else; counted as what it tells the sender.
            _ => self.unsupported += 1,
        }
    }
}

/// Why a mode request was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModeRefusal {
    /// A NaN or infinite parameter.
    NonFinite,
    /// No MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, or a custom mode that is neither 4 nor 15.
    Invalid,
}

/// The mode asked for by `base_mode` and `custom_mode` (DO_SET_MODE's param1 and param2, or
/// SET_MODE's fields).
pub fn requested_mode(base_mode: f32, custom_mode: f32) -> Result<FlightMode, ModeRefusal> {
    if !(base_mode.is_finite() && custom_mode.is_finite()) {
        return Err(ModeRefusal::NonFinite);
    }
    let flag = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits();
    if base_mode < 0.0 || base_mode.fract() != 0.0 || (base_mode as u32) & u32::from(flag) == 0 {
        return Err(ModeRefusal::Invalid);
    }
    if custom_mode < 0.0 || custom_mode.fract() != 0.0 {
        return Err(ModeRefusal::Invalid);
    }
    FlightMode::from_custom_mode(custom_mode as u32).map_err(|_| ModeRefusal::Invalid)
}

/// Carries out one command that the streams did not take, returning its result. `command` is
/// `None` for an id the dialect does not know.
pub fn execute(
    runtime: &mut VehicleRuntime,
    command: Option<MavCmd>,
    params: [f32; 7],
    counters: &mut CommandCounters,
) -> MavResult {
    let result = match command {
        Some(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM) => match params[0] {
            p @ (0.0 | 1.0) => {
                runtime.set_armed(p == 1.0);
                MavResult::MAV_RESULT_ACCEPTED
            }
            p => {
                if !p.is_finite() {
                    counters.non_finite += 1;
                }
                MavResult::MAV_RESULT_DENIED
            }
        },
        Some(MavCmd::MAV_CMD_DO_SET_MODE) => match requested_mode(params[0], params[1]) {
            Ok(mode) => {
                runtime.set_flight_mode(mode);
                MavResult::MAV_RESULT_ACCEPTED
            }
            Err(why) => {
                if why == ModeRefusal::NonFinite {
                    counters.non_finite += 1;
                }
                MavResult::MAV_RESULT_DENIED
            }
        },
        _ => MavResult::MAV_RESULT_UNSUPPORTED,
    };
    counters.count(result);
    result
}

/// The deprecated SET_MODE message: the same effect as DO_SET_MODE, without an answer.
pub fn set_mode(
    runtime: &mut VehicleRuntime,
    base_mode: u8,
    custom_mode: u32,
    counters: &mut CommandCounters,
) {
    match requested_mode(f32::from(base_mode), custom_mode as f32) {
        Ok(mode) => {
            runtime.set_flight_mode(mode);
            counters.set_mode += 1;
        }
        Err(_) => counters.set_mode_refused += 1,
    }
}
