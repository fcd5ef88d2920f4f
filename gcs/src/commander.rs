//! The ground station's command handshake with each vehicle, as a pure core: it puts every
//! vehicle in FORMATION mode and arms it with COMMAND_LONG (`MAV_CMD_DO_SET_MODE` with custom
//! mode 15, `MAV_CMD_COMPONENT_ARM_DISARM` 1), retries until each command is acknowledged
//! ACCEPTED and the vehicle's heartbeat agrees, reports a vehicle that refuses or stays
//! silent, leaves alone (and reports) an operator who changes the mode afterwards, and on exit
//! puts every vehicle in HOLD with a bounded wait for the acknowledgements.
//!
//! It is fed by [`crate::ground::GroundStation`] (heartbeats, COMMAND_ACKs, restarts seen by
//! the telemetry clock going back) and hands its commands back to it, which sends them like
//! its setpoints: framed and signed by the driver on the vehicle's own signing stream.
//!
//! Time: `now` is seconds on the ground station's clock. Nothing here reads a clock, so the
//! network world runs it deterministically on virtual time.

use proto::contract::{FlightMode, VehicleStatus, VEHICLE_COMPONENT_ID};
use proto::dialect::{MavCmd, MavModeFlag, MavResult, COMMAND_LONG_DATA};
use proto::MavMessage;
use serde::Serialize;
use std::collections::BTreeMap;

/// Retry period of a command without an answer, before the vehicle's link delay is added
/// [s]: a vehicle answers within a control step, so an ACK not back within this plus the
/// round trip is lost.
pub const RETRY_BASE: f64 = 0.5;

/// Tries without any acknowledgement after which a vehicle is reported as not answering
/// (the station keeps trying: a link that comes back still gets its vehicle armed).
pub const NO_ANSWER_AFTER: u32 = 5;

/// One of the two commands of the handshake (and the HOLD of the exit).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Order {
    /// `MAV_CMD_DO_SET_MODE` to FORMATION (custom mode 15).
    Formation,
    /// `MAV_CMD_COMPONENT_ARM_DISARM` 1.
    Arm,
    /// `MAV_CMD_DO_SET_MODE` to HOLD (custom mode 4), on exit.
    Hold,
}

impl Order {
    /// The COMMAND_LONG carrying it to `target`, the `confirmation` byte counting re-sends
    /// as the command protocol asks.
    pub fn message(self, target: u8, confirmation: u8) -> MavMessage {
        let custom = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32;
        let (command, param1, param2) = match self {
            Order::Formation => (
                MavCmd::MAV_CMD_DO_SET_MODE,
                custom,
                FlightMode::Formation.custom_mode() as f32,
            ),
            Order::Hold => (
                MavCmd::MAV_CMD_DO_SET_MODE,
                custom,
                FlightMode::Hold.custom_mode() as f32,
            ),
            Order::Arm => (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0),
        };
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1,
            param2,
            param3: 0.0,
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

    /// Its name in logs.
    pub fn name(self) -> &'static str {
        match self {
            Order::Formation => "mode FORMATION",
            Order::Arm => "arm",
            Order::Hold => "mode HOLD",
        }
    }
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
    /// A command was refused (the result is in `last_result`); not retried.
    Refused,
    /// [`NO_ANSWER_AFTER`] tries went unanswered; still retrying.
    NoAnswer,
    /// Once ready, someone else (an operator) disarmed it or changed its mode: reported, not
    /// undone.
    Operator,
}

impl Phase {
    /// Its name for tables and logs.
    pub fn name(self) -> &'static str {
        match self {
            Phase::Waiting => "waiting",
            Phase::Commanding => "commanding",
            Phase::Ready => "ready",
            Phase::Refused => "refused",
            Phase::NoAnswer => "no answer",
            Phase::Operator => "operator",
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

/// Something the commander wants logged.
#[derive(Debug, Clone, PartialEq)]
pub enum CommandEvent {
    /// Armed in FORMATION after this many tries.
    Ready(u32),
    /// A command was refused with this result.
    Refused(Order, &'static str),
    /// This many tries went unanswered.
    NoAnswer(u32),
    /// Someone else changed its state once it was ready: not undone.
    Operator(VehicleStatus),
    /// Back armed in FORMATION after an operator's change (by the operator's hand).
    Rejoined,
    /// The exit's HOLD: acknowledged, refused or unanswered.
    Exit(ExitResult),
}

/// The handshake state of one vehicle.
#[derive(Debug, Clone, Serialize)]
pub struct VehicleCommand {
    /// Where it stands.
    pub phase: Phase,
    /// Tries in this session (each sends the commands not yet done).
    pub attempts: u32,
    /// COMMAND_LONGs sent in total, over every session and the exit.
    pub sent: u64,
    /// Sessions: the first heartbeat and each restart of the vehicle.
    pub sessions: u32,
    /// The last answer it gave.
    pub last_result: Option<Answer>,
    /// The exit's HOLD, once the exit began.
    pub exit: Option<ExitResult>,
    /// Tries of the exit's HOLD.
    pub exit_attempts: u32,
    /// Retry period [s]: [`RETRY_BASE`] plus twice its configured delay.
    pub retry: f64,
    #[serde(skip)]
    accepted: [bool; 2],
    #[serde(skip)]
    answered: bool,
    #[serde(skip)]
    status: Option<VehicleStatus>,
    #[serde(skip)]
    next_try: Option<f64>,
}

impl VehicleCommand {
    fn new(retry: f64) -> Self {
        Self {
            phase: Phase::Waiting,
            attempts: 0,
            sent: 0,
            sessions: 0,
            last_result: None,
            exit: None,
            exit_attempts: 0,
            retry,
            accepted: [false; 2],
            answered: false,
            status: None,
            next_try: None,
        }
    }

    fn start_session(&mut self, now: f64) {
        self.sessions += 1;
        self.attempts = 0;
        self.accepted = [false; 2];
        self.answered = false;
        self.phase = Phase::Commanding;
        self.next_try = Some(now);
    }

    /// What the heartbeat shows of each command's effect: [mode FORMATION, armed].
    fn confirmed(&self) -> [bool; 2] {
        self.status
            .map_or([false; 2], |s| [s.mode == FlightMode::Formation, s.armed])
    }

    /// Ready once both commands were accepted and the heartbeat shows their effect.
    fn check_ready(&mut self) -> Option<CommandEvent> {
        let c = self.confirmed();
        if matches!(self.phase, Phase::Commanding | Phase::NoAnswer)
            && self.accepted == [true; 2]
            && c == [true; 2]
        {
            self.phase = Phase::Ready;
            self.next_try = None;
            return Some(CommandEvent::Ready(self.attempts));
        }
        None
    }
}

/// MAV_RESULT by name without its prefix.
pub fn result_name(r: MavResult) -> &'static str {
    match r {
        MavResult::MAV_RESULT_ACCEPTED => "ACCEPTED",
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED => "TEMPORARILY_REJECTED",
        MavResult::MAV_RESULT_DENIED => "DENIED",
        MavResult::MAV_RESULT_UNSUPPORTED => "UNSUPPORTED",
        MavResult::MAV_RESULT_FAILED => "FAILED",
        MavResult::MAV_RESULT_IN_PROGRESS => "IN_PROGRESS",
        MavResult::MAV_RESULT_CANCELLED => "CANCELLED",
        _ => "OTHER",
    }
}

/// The commander of a fleet.
#[derive(Debug, Clone)]
pub struct Commander {
    vehicles: BTreeMap<u8, VehicleCommand>,
    /// Station time by which the exit's wait ends, once it began.
    exit_deadline: Option<f64>,
    events: Vec<(f64, u8, CommandEvent)>,
}

impl Commander {
    /// A commander for `vehicles`: (system id, configured one-way delay to it [s]).
    pub fn new(vehicles: impl IntoIterator<Item = (u8, f64)>) -> Self {
        Self {
            vehicles: vehicles
                .into_iter()
                .map(|(id, delay)| (id, VehicleCommand::new(RETRY_BASE + 2.0 * delay.max(0.0))))
                .collect(),
            exit_deadline: None,
            events: Vec::new(),
        }
    }

    /// The state of every vehicle by system id.
    pub fn vehicles(&self) -> &BTreeMap<u8, VehicleCommand> {
        &self.vehicles
    }

    /// Events since the last call: (station time, system id, event).
    pub fn take_events(&mut self) -> Vec<(f64, u8, CommandEvent)> {
        std::mem::take(&mut self.events)
    }

    /// True when no vehicle is still being commanded: each is ready, refused, or in an
    /// operator's hands. A silent vehicle is not settled (it may still answer).
    pub fn settled(&self) -> bool {
        self.vehicles
            .values()
            .all(|v| matches!(v.phase, Phase::Ready | Phase::Refused | Phase::Operator))
    }

    /// A heartbeat from `id` with `status` at `now`. The first one starts its session; one
    /// that already shows it armed in FORMATION (a ground station that restarted while the
    /// fleet ran) needs no command.
    pub fn on_heartbeat(&mut self, now: f64, id: u8, status: VehicleStatus) {
        let Some(v) = self.vehicles.get_mut(&id) else {
            return;
        };
        v.status = Some(status);
        if v.phase == Phase::Waiting && self.exit_deadline.is_none() {
            v.start_session(now);
            if v.confirmed() == [true; 2] {
                v.accepted = [true; 2];
            }
        }
        let formed = status.armed && status.mode == FlightMode::Formation;
        let event = match v.phase {
            Phase::Ready if !formed && self.exit_deadline.is_none() => {
                v.phase = Phase::Operator;
                Some(CommandEvent::Operator(status))
            }
            Phase::Operator if formed => {
                v.phase = Phase::Ready;
                Some(CommandEvent::Rejoined)
            }
            _ => v.check_ready(),
        };
        if let Some(e) = event {
            self.events.push((now, id, e));
        }
    }

    /// Vehicle `id` restarted (its clock went back): a new session, it boots disarmed.
    pub fn on_restart(&mut self, now: f64, id: u8) {
        if self.exit_deadline.is_some() {
            return;
        }
        if let Some(v) = self.vehicles.get_mut(&id) {
            v.status = None;
            v.start_session(now);
        }
    }

    /// A COMMAND_ACK from `id` for `command` with `result`, addressed to us.
    pub fn on_ack(&mut self, now: f64, id: u8, command: MavCmd, result: MavResult) {
        let Some(v) = self.vehicles.get_mut(&id) else {
            return;
        };
        let order = match (command, self.exit_deadline.is_some()) {
            (MavCmd::MAV_CMD_DO_SET_MODE, true) => Order::Hold,
            (MavCmd::MAV_CMD_DO_SET_MODE, false) => Order::Formation,
            (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, false) => Order::Arm,
            _ => return,
        };
        if result == MavResult::MAV_RESULT_IN_PROGRESS {
            return;
        }
        v.answered = true;
        v.last_result = Some(Answer {
            order,
            result: result_name(result),
        });
        let accepted = result == MavResult::MAV_RESULT_ACCEPTED;
        let event = if order == Order::Hold {
            match v.exit {
                Some(ExitResult::Pending) => {
                    let r = if accepted {
                        ExitResult::Accepted
                    } else {
                        ExitResult::Refused
                    };
                    v.exit = Some(r);
                    Some(CommandEvent::Exit(r))
                }
                _ => None,
            }
        } else if !matches!(v.phase, Phase::Commanding | Phase::NoAnswer) {
            None
        } else if accepted {
            v.accepted[(order == Order::Arm) as usize] = true;
            v.check_ready()
        } else {
            v.phase = Phase::Refused;
            v.next_try = None;
            Some(CommandEvent::Refused(order, result_name(result)))
        };
        if let Some(e) = event {
            self.events.push((now, id, e));
        }
    }

    /// Station time of the next retry (or of the end of the exit's wait).
    pub fn next_deadline(&self) -> f64 {
        self.vehicles
            .values()
            .filter_map(|v| v.next_try)
            .chain(self.exit_deadline)
            .fold(f64::INFINITY, f64::min)
    }

    /// The commands due at `now`, as (target system id, COMMAND_LONG).
    pub fn poll(&mut self, now: f64) -> Vec<(u8, MavMessage)> {
        let mut out = Vec::new();
        let exiting = self.exit_deadline.is_some();
        for (&id, v) in &mut self.vehicles {
            let Some(at) = v.next_try.filter(|t| *t <= now) else {
                continue;
            };
            v.next_try = Some(at.max(now - v.retry) + v.retry);
            if exiting {
                if v.exit == Some(ExitResult::Pending) {
                    let confirmation = u8::try_from(v.exit_attempts).unwrap_or(u8::MAX);
                    v.exit_attempts += 1;
                    out.push((id, Order::Hold.message(id, confirmation)));
                    v.sent += 1;
                } else {
                    v.next_try = None;
                }
                continue;
            }
            let confirmation = u8::try_from(v.attempts).unwrap_or(u8::MAX);
            v.attempts += 1;
            // Each command until accepted and seen in the heartbeat: an ACK can be lost, a
            // heartbeat tells the truth.
            let confirmed = v.confirmed();
            for (i, order) in [Order::Formation, Order::Arm].into_iter().enumerate() {
                if !(v.accepted[i] && confirmed[i]) {
                    out.push((id, order.message(id, confirmation)));
                    v.sent += 1;
                }
            }
            if v.attempts == NO_ANSWER_AFTER && !v.answered {
                v.phase = Phase::NoAnswer;
                self.events
                    .push((now, id, CommandEvent::NoAnswer(NO_ANSWER_AFTER)));
            }
        }
        if let Some(deadline) = self.exit_deadline.filter(|d| *d <= now) {
            let _ = deadline;
            for (&id, v) in &mut self.vehicles {
                if v.exit == Some(ExitResult::Pending) {
                    v.exit = Some(ExitResult::NoAnswer);
                    v.next_try = None;
                    self.events
                        .push((now, id, CommandEvent::Exit(ExitResult::NoAnswer)));
                }
            }
        }
        out
    }

    /// Begins the exit at `now`: HOLD to every vehicle, retried like the handshake, until
    /// each answered or [`Commander::exit_wait`] has passed. The handshake stops.
    pub fn begin_exit(&mut self, now: f64) {
        if self.exit_deadline.is_some() {
            return;
        }
        self.exit_deadline = Some(now + self.exit_wait());
        for v in self.vehicles.values_mut() {
            v.exit = Some(ExitResult::Pending);
            v.next_try = Some(now);
        }
    }

    /// How long the exit waits for the HOLD's acknowledgements [s]: the longest retry period
    /// plus [`RETRY_BASE`], so every vehicle gets at least two tries.
    pub fn exit_wait(&self) -> f64 {
        RETRY_BASE
            + self
                .vehicles
                .values()
                .map(|v| v.retry)
                .fold(RETRY_BASE, f64::max)
    }

    /// True once the exit began and every vehicle answered its HOLD or the wait is over.
    pub fn exit_done(&self, now: f64) -> bool {
        self.exit_deadline.is_some_and(|d| {
            now >= d
                || self
                    .vehicles
                    .values()
                    .all(|v| v.exit != Some(ExitResult::Pending))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::contract::VehicleMode;

    const DISARMED_HOLD: VehicleStatus = VehicleStatus {
        mode: FlightMode::Hold,
        armed: false,
        state: VehicleMode::Holding,
    };

    fn commander() -> Commander {
        Commander::new([(1, 0.0), (2, 0.4)])
    }

    fn orders(out: &[(u8, MavMessage)]) -> Vec<(u8, MavCmd, f32, f32, u8)> {
        out.iter()
            .map(|(id, m)| match m {
                MavMessage::COMMAND_LONG(d) => {
                    assert_eq!((d.target_system, d.target_component), (*id, 1));
                    (*id, d.command, d.param1, d.param2, d.confirmation)
                }
                other => panic!("not a command: {other:?}"),
            })
            .collect()
    }

    use MavCmd::{MAV_CMD_COMPONENT_ARM_DISARM as ARM, MAV_CMD_DO_SET_MODE as MODE};
    use MavResult::{MAV_RESULT_ACCEPTED as OK, MAV_RESULT_DENIED as DENIED};

    #[test]
    fn a_vehicle_is_commanded_retried_and_ready_once_acked_and_confirmed() {
        let mut c = commander();
        assert!(c.poll(0.0).is_empty(), "nothing before a heartbeat");
        c.on_heartbeat(0.1, 2, DISARMED_HOLD);
        assert_eq!(c.next_deadline(), 0.1);
        assert_eq!(
            orders(&c.poll(0.1)),
            vec![(2, MODE, 1.0, 15.0, 0), (2, ARM, 1.0, 0.0, 0)]
        );
        // Retried every 0.5 + 2 x 0.4 s, the confirmation byte counting the re-sends.
        assert!(c.poll(1.3).is_empty());
        assert!((c.next_deadline() - 1.4).abs() < 1e-9);
        assert_eq!(orders(&c.poll(1.41))[0].4, 1);
        // The mode is acknowledged, but until the heartbeat shows it, it is sent again.
        c.on_ack(1.8, 2, MODE, OK);
        c.on_ack(1.8, 2, ARM, OK);
        assert_eq!(c.vehicles()[&2].phase, Phase::Commanding);
        c.on_heartbeat(
            1.81,
            2,
            VehicleStatus::new(FlightMode::Formation, false, VehicleMode::Holding),
        );
        assert_eq!(orders(&c.poll(2.72)), vec![(2, ARM, 1.0, 0.0, 2)]);
        c.on_heartbeat(2.8, 2, VehicleStatus::formation(VehicleMode::Holding));
        let v = &c.vehicles()[&2];
        assert_eq!((v.phase, v.attempts, v.sent), (Phase::Ready, 3, 5));
        assert_eq!(c.next_deadline(), f64::INFINITY, "nothing more to send");
        assert_eq!(c.take_events(), vec![(2.8, 2, CommandEvent::Ready(3))]);
        assert!(!c.settled(), "vehicle 1 never heard");
    }

    #[test]
    fn refusals_and_silence_are_reported_and_an_operator_is_not_fought() {
        let mut c = commander();
        c.on_heartbeat(0.0, 1, DISARMED_HOLD);
        c.on_heartbeat(0.0, 2, DISARMED_HOLD);
        c.poll(0.0);
        c.on_ack(0.01, 1, MODE, DENIED);
        assert_eq!(c.vehicles()[&1].phase, Phase::Refused);
        assert_eq!(
            c.vehicles()[&1].last_result,
            Some(Answer {
                order: Order::Formation,
                result: "DENIED"
            })
        );
        // Vehicle 2 never answers: reported after five tries, and still tried.
        let mut t = 0.0;
        for _ in 0..6 {
            t += 1.3;
            let out = c.poll(t);
            assert!(
                out.iter().all(|(id, _)| *id == 2),
                "a refusal is not retried"
            );
        }
        assert_eq!(c.vehicles()[&2].phase, Phase::NoAnswer);
        let events = c.take_events();
        assert!(events.contains(&(0.01, 1, CommandEvent::Refused(Order::Formation, "DENIED"))));
        assert!(events.iter().any(|e| e.2 == CommandEvent::NoAnswer(5)));
        // It answers at last, and is ready.
        c.on_ack(t, 2, MODE, OK);
        c.on_ack(t, 2, ARM, OK);
        c.on_heartbeat(t, 2, VehicleStatus::formation(VehicleMode::Tracking));
        assert_eq!(c.vehicles()[&2].phase, Phase::Ready);
        // An operator puts it in HOLD: reported, not commanded back.
        let hold = VehicleStatus::new(FlightMode::Hold, true, VehicleMode::Holding);
        c.on_heartbeat(t + 1.0, 2, hold);
        assert_eq!(c.vehicles()[&2].phase, Phase::Operator);
        assert!(c.poll(t + 10.0).is_empty());
        assert!(c.settled());
        assert!(c
            .take_events()
            .contains(&(t + 1.0, 2, CommandEvent::Operator(hold))));
        // A failsafe hold in FORMATION is not an operator's doing.
        c.on_heartbeat(t + 11.0, 2, VehicleStatus::formation(VehicleMode::Holding));
        assert_eq!(c.vehicles()[&2].phase, Phase::Ready);
    }

    #[test]
    fn a_restart_starts_a_new_session_and_an_armed_vehicle_needs_no_command() {
        let mut c = commander();
        c.on_heartbeat(0.0, 2, VehicleStatus::formation(VehicleMode::Tracking));
        assert_eq!(c.vehicles()[&2].phase, Phase::Ready);
        assert!(c.poll(0.0).is_empty());
        c.on_restart(5.0, 2);
        c.on_heartbeat(5.0, 2, DISARMED_HOLD);
        assert_eq!(c.vehicles()[&2].sessions, 2);
        assert_eq!(
            orders(&c.poll(5.0)).len(),
            2,
            "the restarted vehicle is armed again"
        );
    }

    #[test]
    fn exit_sends_hold_to_everyone_and_waits_a_bounded_time() {
        let mut c = commander();
        c.on_heartbeat(0.0, 1, VehicleStatus::formation(VehicleMode::Tracking));
        c.on_heartbeat(0.0, 2, VehicleStatus::formation(VehicleMode::Tracking));
        c.take_events();
        c.begin_exit(10.0);
        assert!((c.exit_wait() - 1.8).abs() < 1e-9);
        assert_eq!(
            orders(&c.poll(10.0)),
            vec![(1, MODE, 1.0, 4.0, 0), (2, MODE, 1.0, 4.0, 0)]
        );
        c.on_ack(10.01, 1, MODE, OK);
        assert!(!c.exit_done(10.5));
        // Vehicle 2 is tried again after its retry period, then given up at the bound.
        assert_eq!(orders(&c.poll(11.3)), vec![(2, MODE, 1.0, 4.0, 1)]);
        assert!(!c.exit_done(11.7));
        c.poll(11.8);
        assert!(c.exit_done(11.8));
        assert_eq!(c.vehicles()[&1].exit, Some(ExitResult::Accepted));
        assert_eq!(c.vehicles()[&2].exit, Some(ExitResult::NoAnswer));
        assert_eq!(
            c.take_events(),
            vec![
                (10.01, 1, CommandEvent::Exit(ExitResult::Accepted)),
                (11.8, 2, CommandEvent::Exit(ExitResult::NoAnswer))
            ]
        );
        // The HOLD it asked for is not an operator's doing.
        c.on_heartbeat(
            12.0,
            1,
            VehicleStatus::new(FlightMode::Hold, true, VehicleMode::Holding),
        );
        assert_eq!(c.vehicles()[&1].phase, Phase::Ready);
    }
}
