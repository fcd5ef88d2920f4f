//! The command handshake's vocabulary: the orders the commander sends (arm, the mode, HOLD),
//! the phases a vehicle goes through, what it answers, why it refuses (a stock firmware's own
//! words, and whether they pass with time) and the events the handshake reports.

use proto::autopilot::{ardupilot_rover, px4, Autopilot};
use proto::contract::{FlightMode, StockStatus, VehicleStatus, VEHICLE_COMPONENT_ID};
use proto::dialect::{MavCmd, MavModeFlag, COMMAND_LONG_DATA};
use proto::MavMessage;
use serde::Serialize;

/// Whether a stock firmware's reason for refusing a command says that it will not pass by
/// waiting: a parameter it reports out of range or not allowed, a calibration, a radio or a
/// battery that needs a person, a frame or firmware that does not fit. Anything else (the EKF,
/// the AHRS, GPS, a position estimate, a system still initialising, an Offboard stream that
/// is not there yet) is taken to pass with time.
pub fn will_not_pass(reason: &str) -> bool {
    const PERSISTENT: [&str; 14] = [
        "too low",
        "too high",
        "not allowed",
        "calibrat",
        "check firmware",
        "frame_class",
        "radio min",
        "radio max",
        "battery",
        "windvane",
        "mode not armable",
        "parameter",
        "disabled",
        "not supported",
    ];
    let r = reason.to_ascii_lowercase();
    PERSISTENT.iter().any(|p| r.contains(p))
}

/// Whether a STATUSTEXT of `severity` saying `text` gives a reason for a refusal: a warning or
/// worse, or one of the firmwares' arming-check prefixes.
pub fn is_reason(severity: proto::dialect::MavSeverity, text: &str) -> bool {
    use proto::dialect::MavSeverity as S;
    let t = text.trim_start().to_ascii_lowercase();
    matches!(
        severity,
        S::MAV_SEVERITY_EMERGENCY
            | S::MAV_SEVERITY_ALERT
            | S::MAV_SEVERITY_CRITICAL
            | S::MAV_SEVERITY_ERROR
            | S::MAV_SEVERITY_WARNING
    ) || ["prearm", "arm:", "arming", "preflight"]
        .iter()
        .any(|p| t.starts_with(p))
}

/// One of the commands of the handshake (and the HOLD of the exit and of a lost leader).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Order {
    /// `MAV_CMD_DO_SET_MODE` to FORMATION (custom mode 15).
    Formation,
    /// `MAV_CMD_DO_SET_MODE` to ArduPilot Rover's GUIDED (custom mode 15).
    Guided,
    /// `MAV_CMD_DO_SET_MODE` to PX4's OFFBOARD (main mode 6).
    Offboard,
    /// `MAV_CMD_COMPONENT_ARM_DISARM` 1.
    Arm,
    /// `MAV_CMD_DO_SET_MODE` to HOLD (custom mode 4; PX4 AUTO.LOITER), on exit and while a
    /// vehicle is held ([`HoldCause`]).
    Hold,
    /// `MAV_CMD_COMPONENT_ARM_DISARM` 0: the operator's disarm.
    Disarm,
}

/// Why a vehicle is held: it stays in HOLD, with no setpoints, while any cause holds it, and
/// is commanded back into its mode when the last one is released.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum HoldCause {
    /// The leader is lost or stale (stock followers only: ours hold by themselves when their
    /// setpoints stop).
    Leader,
    /// The operator held it (one vehicle, or every vehicle at once), or disarmed it.
    Operator,
    /// It is outside the scenario's fence.
    Fence,
    /// It came closer to another vehicle than the scenario's hard separation limit.
    Separation,
}

impl HoldCause {
    /// Its name in logs and tables.
    pub fn name(self) -> &'static str {
        match self {
            HoldCause::Leader => "leader lost",
            HoldCause::Operator => "operator",
            HoldCause::Fence => "fence",
            HoldCause::Separation => "separation",
        }
    }
}

impl Order {
    /// The mode order that makes a vehicle of `autopilot` follow setpoints.
    pub fn follow(autopilot: Autopilot) -> Order {
        match autopilot {
            Autopilot::Formation => Order::Formation,
            Autopilot::ArdupilotRover => Order::Guided,
            Autopilot::Px4 => Order::Offboard,
        }
    }

    /// The COMMAND_LONG carrying it to `target`, one of ours, the `confirmation` byte
    /// counting re-sends as the command protocol asks.
    pub fn message(self, target: u8, confirmation: u8) -> MavMessage {
        self.command(Autopilot::Formation, target, confirmation)
    }

    /// The COMMAND_LONG carrying it to `target`, which runs `autopilot`, in that autopilot's
    /// mode numbers.
    pub fn command(self, autopilot: Autopilot, target: u8, confirmation: u8) -> MavMessage {
        let custom = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32;
        let mode = MavCmd::MAV_CMD_DO_SET_MODE;
        let (command, param1, param2, param3) = match (self, autopilot) {
            (Order::Formation, _) => (
                mode,
                custom,
                FlightMode::Formation.custom_mode() as f32,
                0.0,
            ),
            (Order::Guided, _) => (mode, custom, ardupilot_rover::GUIDED as f32, 0.0),
            (Order::Offboard, _) => (mode, custom, f32::from(px4::MAIN_OFFBOARD), 0.0),
            (Order::Hold, Autopilot::Px4) => (
                mode,
                custom,
                f32::from(px4::MAIN_AUTO),
                f32::from(px4::SUB_AUTO_LOITER),
            ),
            (Order::Hold, _) => (mode, custom, FlightMode::Hold.custom_mode() as f32, 0.0),
            (Order::Arm, _) => (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0, 0.0),
            (Order::Disarm, _) => (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 0.0, 0.0),
        };
        command_long(target, command, [param1, param2, param3], confirmation)
    }

    /// Its name in logs.
    pub fn name(self) -> &'static str {
        match self {
            Order::Formation => "mode FORMATION",
            Order::Guided => "mode GUIDED",
            Order::Offboard => "mode OFFBOARD",
            Order::Arm => "arm",
            Order::Hold => "mode HOLD",
            Order::Disarm => "disarm",
        }
    }
}

/// A COMMAND_LONG `command` with its first three params `p` (the rest 0) to vehicle
/// `target`'s autopilot component, the `confirmation` byte counting re-sends.
pub(crate) fn command_long(
    target: u8,
    command: MavCmd,
    p: [f32; 3],
    confirmation: u8,
) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: 0.0,
        param5: 0.0,
        param6: 0.0,
        param7: 0.0,
        command,
        target_system: target,
        target_component: VEHICLE_COMPONENT_ID,
        confirmation,
    })
}

/// Where a vehicle's handshake stands in its current session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// No heartbeat yet.
    Waiting,
    /// Commands sent, not yet all acknowledged and confirmed by the heartbeat.
    Commanding,
    /// Armed in FORMATION, acknowledged and confirmed.
    Ready,
    /// A stock firmware answered "not now" (its arming checks fail, its EKF is not ready):
    /// tried again until the arming timeout, the firmware's words in `reason`.
    PreArm,
    /// A command was refused (the result is in `last_result`, the firmware's words in
    /// `reason`); not retried.
    Refused,
    /// [`NO_ANSWER_AFTER`] tries went unanswered; still retrying.
    NoAnswer,
    /// Once ready, someone else (an operator) disarmed it or changed its mode: reported, not
    /// undone. A stock vehicle gets no setpoints until it is back armed in the mode.
    Operator,
    /// A stock vehicle acknowledged a command ACCEPTED but its heartbeat never showed it
    /// within [`UNCONFIRMED_AFTER`]: reported, no longer commanded, until its heartbeat shows
    /// it armed in the mode.
    Unconfirmed,
    /// Put in HOLD for one or more [`HoldCause`]s (a stock vehicle while the leader is lost,
    /// any vehicle by the operator, the fence or the separation limit); no setpoints;
    /// commanded back into the mode when the last cause is released.
    Held,
}

impl Phase {
    /// Its name for tables and logs.
    pub fn name(self) -> &'static str {
        match self {
            Phase::Waiting => "waiting",
            Phase::Commanding => "commanding",
            Phase::PreArm => "pre-arm",
            Phase::Ready => "ready",
            Phase::Refused => "refused",
            Phase::NoAnswer => "no answer",
            Phase::Operator => "operator",
            Phase::Unconfirmed => "unconfirmed",
            Phase::Held => "held",
        }
    }
}

/// How the exit's HOLD went for one vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ExitResult {
    /// Sent, no answer yet.
    Pending,
    /// Acknowledged ACCEPTED.
    Accepted,
    /// Answered with another result (see `last_result`).
    Refused,
    /// No answer within the exit's wait.
    NoAnswer,
}

/// A command's answer as the reports show it: which command, which result.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Answer {
    /// The command.
    pub order: Order,
    /// The MAV_RESULT, by name without its prefix (`ACCEPTED`, `DENIED`, ...).
    pub result: &'static str,
}

/// Whether a stock firmware's refusal passes with time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Refusal {
    /// Its checks fail for now (pre-arm, EKF not ready): tried again.
    #[serde(rename = "pre-arm")]
    PreArm,
    /// A reason that does not pass by waiting ([`will_not_pass`]), or the arming timeout
    /// passed: not tried again.
    #[serde(rename = "will not pass")]
    WillNotPass,
}

/// What a vehicle's heartbeat showed: one of ours, or a stock autopilot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// One of ours.
    Formation(VehicleStatus),
    /// ArduPilot Rover or PX4.
    Stock(StockStatus),
}

impl From<VehicleStatus> for Status {
    fn from(s: VehicleStatus) -> Self {
        Status::Formation(s)
    }
}

impl From<StockStatus> for Status {
    fn from(s: StockStatus) -> Self {
        Status::Stock(s)
    }
}

impl Status {
    /// A stock firmware still booting ([`StockStatus::initialising`]).
    pub fn initialising(self) -> bool {
        matches!(self, Status::Stock(s) if s.initialising())
    }

    /// In the mode that follows setpoints (FORMATION, GUIDED, OFFBOARD).
    pub fn following(self) -> bool {
        match self {
            Status::Formation(s) => s.mode == FlightMode::Formation,
            Status::Stock(s) => s.following(),
        }
    }

    /// In HOLD (PX4: AUTO.LOITER).
    pub fn holding(self) -> bool {
        match self {
            Status::Formation(s) => s.mode == FlightMode::Hold,
            Status::Stock(s) => s.holding(),
        }
    }

    /// Armed.
    pub fn armed(self) -> bool {
        match self {
            Status::Formation(s) => s.armed,
            Status::Stock(s) => s.armed,
        }
    }

    /// One word (ours) or `autopilot MODE armed|disarmed` (stock), for tables and logs.
    pub fn label(self) -> String {
        match self {
            Status::Formation(s) => s.label().to_string(),
            Status::Stock(s) => s.label(),
        }
    }
}

/// Something the commander wants logged.
#[derive(Debug, Clone, PartialEq)]
pub enum CommandEvent {
    /// Armed in FORMATION after this many tries.
    Ready(u32),
    /// A stock vehicle armed in GUIDED / OFFBOARD after this many tries.
    Following(u32),
    /// A command was refused with this result.
    Refused(Order, &'static str),
    /// A stock firmware answered this command "not now" with this result, for this reason
    /// (its own words, if it gave any): tried again until the arming timeout. Logged when the
    /// phase begins and whenever the reason changes.
    NotYet(Order, &'static str, Option<String>),
    /// A stock firmware refused this command with this result for a reason that will not pass
    /// by waiting ([`will_not_pass`]): not tried again.
    WillNotPass(Order, &'static str, String),
    /// A stock firmware still answered this command "not now" after this many seconds (the
    /// arming timeout), for this reason: given up.
    TimedOut(Order, f64, Option<String>),
    /// This many tries went unanswered.
    NoAnswer(u32),
    /// Someone else changed its state once it was ready: not undone (a stock vehicle gets no
    /// setpoints until it is handed back).
    Operator(Status),
    /// Back armed in FORMATION after an operator's change (by the operator's hand).
    Rejoined,
    /// A stock vehicle is back armed in its mode after a pilot's takeover or an unconfirmed
    /// command (by someone else's hand): commanded again.
    HandedBack,
    /// A stock vehicle acknowledged this command ACCEPTED but its heartbeat did not show it
    /// within [`UNCONFIRMED_AFTER`]: no longer commanded.
    Unconfirmed(Order),
    /// A stock vehicle's heartbeat left the mode it was put in before it was armed (its
    /// firmware changed it: an RC switch, `INITIAL_MODE` once booted): asked again.
    ModeLost(Status),
    /// Held for this cause (put in HOLD, or already held for another).
    Held(HoldCause),
    /// This cause no longer holds it (others may still).
    Released(HoldCause),
    /// The last cause was released (this one): commanded back into its mode.
    Resumed(HoldCause),
    /// The operator's disarm was acknowledged with this result, or the heartbeat showed it
    /// disarmed (`ACCEPTED`).
    Disarmed(&'static str),
    /// The exit's HOLD: acknowledged, refused or unanswered.
    Exit(ExitResult),
}
