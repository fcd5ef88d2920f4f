//! The ground station's command handshake with each vehicle, as a pure core: it puts every
//! vehicle in FORMATION mode and arms it with COMMAND_LONG (`MAV_CMD_DO_SET_MODE` with custom
//! mode 15, `MAV_CMD_COMPONENT_ARM_DISARM` 1), retries until each command is acknowledged
//! ACCEPTED and the vehicle's heartbeat agrees, reports a vehicle that refuses or stays
//! silent, leaves alone (and reports) an operator who changes the mode afterwards, and on exit
//! puts every vehicle in HOLD with a bounded wait for the acknowledgements.
//!
//! Stock followers ([`Autopilot::ArdupilotRover`], [`Autopilot::Px4`]) are commanded in their
//! own autopilot's numbers and order:
//! - ArduPilot Rover: GUIDED (`DO_SET_MODE` param2 15), then, once that is acknowledged, arm;
//!   HOLD is param2 4.
//! - PX4: setpoints must have streamed for [`PX4_PRESTREAM`] (above 2 Hz: no gap longer than
//!   [`PX4_STREAM_GAP`]) before OFFBOARD is asked for (param1 1, param2 main mode 6), then arm;
//!   HOLD is AUTO.LOITER (param2 4, param3 3).
//!
//! A stock firmware refuses to arm while its own checks fail (ArduPilot: `MAV_RESULT_FAILED`
//! with a STATUSTEXT such as `Arm: AHRS: not using configured AHRS type` until its EKF is
//! active, 40-45 s after a cold boot; PX4: `TEMPORARILY_REJECTED`). Such a "not now" answer puts
//! the vehicle in [`Phase::PreArm`]: the command is tried again every [`PREARM_RETRY`] (or its
//! retry period, if longer) for up to the arming timeout ([`ARM_TIMEOUT`] by default,
//! [`Commander::set_arm_timeout`]), with the firmware's own words ([`Commander::on_text`]) kept
//! as the reason. A reason that says the check will not pass by waiting
//! ([`will_not_pass`]: a parameter out of range, a calibration missing) ends it at once as a
//! refusal; so does the timeout. DENIED and UNSUPPORTED are refusals at once, as before.
//!
//! A stock vehicle only gets setpoints ([`Commander::setpoints`]) once it is ready (and a PX4
//! one during its pre-stream). One that acknowledges a command ACCEPTED but whose heartbeat
//! does not show it within [`UNCONFIRMED_AFTER`] is reported [`Phase::Unconfirmed`] and no
//! longer commanded; one that leaves the mode by itself (a pilot takes over) is reported
//! [`Phase::Operator`]; both get setpoints again once their heartbeat shows them armed in the
//! mode (handed back). While the leader is lost ([`Commander::leader`]) every stock vehicle
//! is put in HOLD ([`Phase::Held`]) and back in GUIDED / OFFBOARD when it is fresh again. Our
//! own vehicles hold by themselves when their setpoints stop, so they get none of this.
//!
//! It is fed by [`crate::ground::GroundStation`] (heartbeats, COMMAND_ACKs, restarts seen by
//! the telemetry clock going back) and hands its commands back to it, which sends them like
//! its setpoints: framed and signed by the driver on the vehicle's own signing stream.
//!
//! Time: `now` is seconds on the ground station's clock. Nothing here reads a clock, so the
//! network world runs it deterministically on virtual time.

pub use crate::order::{
    is_reason, will_not_pass, Answer, CommandEvent, ExitResult, HoldCause, Order, Phase, Refusal,
    Status,
};
use proto::autopilot::Autopilot;
use proto::dialect::{MavCmd, MavResult};
use proto::MavMessage;
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};

/// Retry period of a command without an answer, before the vehicle's link delay is added
/// [s]: a vehicle answers within a control step, so an ACK not back within this plus the
/// round trip is lost.
pub const RETRY_BASE: f64 = 0.5;

/// Tries without any acknowledgement after which a vehicle is reported as not answering
/// (the station keeps trying: a link that comes back still gets its vehicle armed).
pub const NO_ANSWER_AFTER: u32 = 5;

/// Retry period of a vehicle whose link delays commands by `delay` [s]: [`RETRY_BASE`] plus
/// twice the delay.
pub(crate) fn retry_period(delay: f64) -> f64 {
    RETRY_BASE + 2.0 * delay.max(0.0)
}

/// Whether the try scheduled in `next_try` is due at `now`; if so, the one after it is
/// scheduled `retry` seconds on (from `now`, when the poll came late).
pub(crate) fn due(next_try: &mut Option<f64>, now: f64, retry: f64) -> bool {
    let Some(at) = next_try.filter(|t| *t <= now) else {
        return false;
    };
    *next_try = Some(at.max(now - retry) + retry);
    true
}

/// The earliest of `times` (infinity if none).
pub(crate) fn earliest(times: impl IntoIterator<Item = f64>) -> f64 {
    times.into_iter().fold(f64::INFINITY, f64::min)
}

/// Counts a try in `attempts`, returning the COMMAND_LONG confirmation it is sent with (the
/// tries before it).
pub(crate) fn count_try(attempts: &mut u32) -> u8 {
    let confirmation = u8::try_from(*attempts).unwrap_or(u8::MAX);
    *attempts += 1;
    confirmation
}

/// How long a PX4 vehicle must have received setpoints before OFFBOARD is asked for [s]: PX4
/// refuses Offboard unless setpoints streamed for a second; 0.2 s more so that a setpoint
/// delayed by jitter does not make the request early.
pub const PX4_PRESTREAM: f64 = 1.2;

/// The longest gap between setpoints that still counts as a stream for PX4 [s]: its 2 Hz.
pub const PX4_STREAM_GAP: f64 = 0.5;

/// A stock vehicle that acknowledged a command ACCEPTED but whose heartbeat does not show it
/// this long after the acknowledgement (plus its retry period, the round trip) is reported
/// [`Phase::Unconfirmed`] [s]: three of its 1 Hz heartbeats.
pub const UNCONFIRMED_AFTER: f64 = 3.0;

/// How long a stock vehicle's command is tried again while its firmware answers "not now"
/// (ArduPilot FAILED, PX4 TEMPORARILY_REJECTED) for a reason that will pass [s], by default:
/// ArduPilot Rover's SITL becomes armable 40-45 s after a cold boot, a real rover's GPS may
/// take longer.
pub const ARM_TIMEOUT: f64 = 120.0;

/// The shortest period between tries of a command the firmware answered "not now" [s]: each
/// try makes ArduPilot run (and report) its arming checks again.
pub const PREARM_RETRY: f64 = 1.0;

/// The most distinct reasons a vehicle's "not now" phase logs (each once).
const MAX_REASONS: usize = 16;

/// The handshake state of one vehicle.
#[derive(Debug, Clone, Serialize)]
pub struct VehicleCommand {
    /// The autopilot it runs.
    pub autopilot: Autopilot,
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
    /// A stock firmware's own words for why it refused or has not yet taken a command (its
    /// latest warning or arming-check STATUSTEXT while commanded), this session.
    pub reason: Option<String>,
    /// Whether that refusal passes with time (`pre-arm`) or not (`will not pass`), once one
    /// came.
    pub refusal: Option<Refusal>,
    /// Station time its firmware first answered "not now" this session [s].
    pub not_ready_since: Option<f64>,
    /// Station time it was last made ready (armed in its mode, confirmed) [s].
    pub ready_at: Option<f64>,
    /// What holds it ([`Phase::Held`] while any does, once it was heard).
    pub holds: BTreeSet<HoldCause>,
    /// The exit's HOLD, once the exit began.
    pub exit: Option<ExitResult>,
    /// Tries of the exit's HOLD.
    pub exit_attempts: u32,
    /// Whether its heartbeat showed HOLD already when the exit began (then only an answer
    /// tells that the exit's HOLD was heard).
    #[serde(skip)]
    held_before_exit: bool,
    /// The last "not now" answer (FAILED, TEMPORARILY_REJECTED): the one a firmware's reason
    /// (its STATUSTEXT) explains, whatever was answered after it.
    #[serde(skip)]
    last_not_now: Option<Answer>,
    /// Retry period [s]: [`RETRY_BASE`] plus twice its configured delay.
    pub retry: f64,
    #[serde(skip)]
    accepted: [bool; 2],
    /// When each was acknowledged ACCEPTED (stock vehicles: the unconfirmed timeout).
    #[serde(skip)]
    accepted_at: [Option<f64>; 2],
    /// Whether the heartbeat showed each accepted command's effect this session.
    #[serde(skip)]
    shown: [bool; 2],
    #[serde(skip)]
    answered: bool,
    #[serde(skip)]
    status: Option<Status>,
    #[serde(skip)]
    next_try: Option<f64>,
    /// PX4: when the current unbroken stream of setpoints began, and the last one.
    #[serde(skip)]
    stream: Option<(f64, f64)>,
    /// Held: the HOLD was acknowledged ACCEPTED.
    #[serde(skip)]
    hold_accepted: bool,
    /// Held: the operator asked for it to be disarmed, and whether that was acknowledged
    /// ACCEPTED.
    #[serde(skip)]
    disarm: Option<bool>,
    /// "Not now" answers in this session (stock vehicles).
    #[serde(skip)]
    rejected: u32,
    /// The firmware's reasons already logged this session.
    #[serde(skip)]
    reasons_seen: Vec<String>,
}

impl VehicleCommand {
    fn new(retry: f64, autopilot: Autopilot) -> Self {
        Self {
            autopilot,
            phase: Phase::Waiting,
            attempts: 0,
            sent: 0,
            sessions: 0,
            last_result: None,
            reason: None,
            refusal: None,
            not_ready_since: None,
            ready_at: None,
            holds: BTreeSet::new(),
            exit: None,
            exit_attempts: 0,
            held_before_exit: false,
            last_not_now: None,
            retry,
            accepted: [false; 2],
            accepted_at: [None; 2],
            shown: [false; 2],
            answered: false,
            status: None,
            next_try: None,
            stream: None,
            hold_accepted: false,
            disarm: None,
            rejected: 0,
            reasons_seen: Vec::new(),
        }
    }

    fn stock(&self) -> bool {
        self.autopilot != Autopilot::Formation
    }

    fn start_session(&mut self, now: f64) {
        self.sessions += 1;
        self.attempts = 0;
        self.accepted = [false; 2];
        self.accepted_at = [None; 2];
        self.shown = [false; 2];
        self.answered = false;
        self.rejected = 0;
        self.last_not_now = None;
        self.reasons_seen.clear();
        self.reason = None;
        self.refusal = None;
        self.not_ready_since = None;
        self.phase = Phase::Commanding;
        self.next_try = Some(now);
    }

    /// What the heartbeat shows of each command's effect: [in its mode, armed].
    fn confirmed(&self) -> [bool; 2] {
        self.status
            .map_or([false; 2], |s| [s.following(), s.armed()])
    }

    /// PX4: setpoints have streamed long enough at `now` for OFFBOARD to be asked for.
    fn streamed(&self, now: f64) -> bool {
        self.stream.is_some_and(|(since, last)| {
            now - last <= PX4_STREAM_GAP && now - since >= PX4_PRESTREAM
        })
    }

    /// A stock vehicle's next try at `now`: the mode until it is acknowledged, then the arm
    /// until it is (what the heartbeat then fails to show is [`Phase::Unconfirmed`]); a PX4
    /// vehicle's mode only once it streamed long enough. Returns the orders to send, or None
    /// (and schedules the next look) when it must wait for the stream.
    fn stock_orders(&mut self, now: f64) -> Option<Vec<Order>> {
        let mut orders = Vec::new();
        if !self.accepted[0] {
            if self.autopilot == Autopilot::Px4 && !self.streamed(now) {
                let at = self.stream.map_or(now + self.retry, |(since, _)| {
                    (since + PX4_PRESTREAM).max(now + 0.02)
                });
                self.next_try = Some(at);
                return None;
            }
            orders.push(Order::follow(self.autopilot));
        }
        if self.accepted[0] && !self.accepted[1] {
            orders.push(Order::Arm);
        }
        Some(orders)
    }

    /// When the first accepted command the heartbeat has not shown yet becomes unconfirmed.
    fn unconfirmed_deadline(&self) -> Option<f64> {
        let confirmed = self.confirmed();
        (0..2)
            .filter(|&i| !confirmed[i])
            .filter_map(|i| self.accepted_at[i])
            .map(|at| at + UNCONFIRMED_AFTER + self.retry)
            .reduce(f64::min)
    }

    /// A stock vehicle whose accepted command the heartbeat has not shown for too long.
    fn unconfirmed(&self, now: f64) -> Option<Order> {
        let confirmed = self.confirmed();
        (0..2).find_map(|i| {
            let late =
                self.accepted_at[i].is_some_and(|at| now - at >= UNCONFIRMED_AFTER + self.retry);
            (late && !confirmed[i]).then(|| {
                if i == 0 {
                    Order::follow(self.autopilot)
                } else {
                    Order::Arm
                }
            })
        })
    }

    /// Ready once both commands were accepted and the heartbeat shows their effect.
    fn check_ready(&mut self, now: f64) -> Option<CommandEvent> {
        let c = self.confirmed();
        if matches!(
            self.phase,
            Phase::Commanding | Phase::NoAnswer | Phase::PreArm
        ) && self.accepted == [true; 2]
            && c == [true; 2]
        {
            self.phase = Phase::Ready;
            self.next_try = None;
            self.ready_at = Some(now);
            return Some(if self.stock() {
                CommandEvent::Following(self.attempts)
            } else {
                CommandEvent::Ready(self.attempts)
            });
        }
        None
    }
}

impl VehicleCommand {
    /// Its check will not pass: refused, no more tries.
    fn refuse(&mut self) {
        self.phase = Phase::Refused;
        self.refusal = Some(Refusal::WillNotPass);
        self.next_try = None;
    }

    /// Puts it in [`Phase::Held`] at `now`: HOLD sent until acknowledged or shown.
    fn enter_held(&mut self, now: f64) {
        self.phase = Phase::Held;
        self.attempts = 0;
        self.hold_accepted = false;
        self.stream = None;
        self.next_try = Some(now);
    }

    /// Out of [`Phase::Held`] at `now`: a new try of its handshake (the same session), the
    /// arm counted done if it is still armed.
    fn leave_held(&mut self, now: f64) {
        let armed = self.confirmed()[1];
        let sessions = self.sessions;
        self.start_session(now);
        self.sessions = sessions;
        self.disarm = None;
        if armed {
            self.accepted[1] = true;
        }
    }

    /// Held, it still needs a command: the HOLD until acknowledged or shown, the operator's
    /// disarm until acknowledged or shown.
    fn hold_pending(&self) -> Vec<Order> {
        let held = self.hold_accepted || self.status.is_some_and(Status::holding);
        let armed = self.status.is_none_or(Status::armed);
        let mut orders = Vec::new();
        if !held {
            orders.push(Order::Hold);
        }
        if self.disarm == Some(false) && armed {
            orders.push(Order::Disarm);
        }
        orders
    }

    /// Its handshake needs nothing more for now.
    fn phase_settled(&self) -> bool {
        matches!(
            self.phase,
            Phase::Ready | Phase::Refused | Phase::Operator | Phase::Unconfirmed | Phase::Held
        )
    }

    /// The command a "not now" answer holds up: the mode until it was accepted, then the arm.
    fn not_now_order(&self) -> Order {
        if self.accepted[0] {
            Order::Arm
        } else {
            Order::follow(self.autopilot)
        }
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
    /// How long "not now" answers are tried again [s].
    arm_timeout: f64,
    /// Station time by which the exit's wait ends, once it began.
    exit_deadline: Option<f64>,
    events: Vec<(f64, u8, CommandEvent)>,
}

impl Commander {
    /// A commander for `vehicles`, all of them ours: (system id, configured one-way delay to
    /// it [s]).
    pub fn new(vehicles: impl IntoIterator<Item = (u8, f64)>) -> Self {
        Self::with_autopilots(
            vehicles
                .into_iter()
                .map(|(id, delay)| (id, delay, Autopilot::Formation)),
        )
    }

    /// A commander for `vehicles` (as [`Commander::with_autopilots`]) whose "not now"
    /// answers are tried again for `arm_timeout` seconds.
    pub fn with_arm_timeout(
        arm_timeout: f64,
        vehicles: impl IntoIterator<Item = (u8, f64, Autopilot)>,
    ) -> Self {
        let mut c = Self::with_autopilots(vehicles);
        c.set_arm_timeout(arm_timeout);
        c
    }

    /// A commander for `vehicles`: (system id, configured one-way delay to it [s], the
    /// autopilot it runs).
    pub fn with_autopilots(vehicles: impl IntoIterator<Item = (u8, f64, Autopilot)>) -> Self {
        Self {
            vehicles: vehicles
                .into_iter()
                .map(|(id, delay, autopilot)| {
                    (id, VehicleCommand::new(retry_period(delay), autopilot))
                })
                .collect(),
            arm_timeout: ARM_TIMEOUT,
            exit_deadline: None,
            events: Vec::new(),
        }
    }

    /// Whether vehicle `id` is to get setpoints now. Ours always (they hold by themselves
    /// when they should not move); a stock vehicle once ready, and a PX4 one also while its
    /// handshake runs (the stream OFFBOARD needs) and while a pilot has it (PX4 ignores
    /// setpoints outside Offboard, and refuses to be put back in Offboard without them).
    pub fn setpoints(&self, id: u8) -> bool {
        let Some(v) = self.vehicles.get(&id) else {
            return false;
        };
        if self.exit_deadline.is_some() {
            return !v.stock();
        }
        if v.phase == Phase::Held {
            return false;
        }
        matches!(
            (v.autopilot, v.phase),
            (Autopilot::Formation, _)
                | (_, Phase::Ready)
                | (
                    Autopilot::Px4,
                    Phase::Commanding | Phase::NoAnswer | Phase::PreArm | Phase::Operator
                )
        )
    }

    /// A setpoint was sent to `id` at `now` (PX4: the stream OFFBOARD waits for).
    pub fn on_setpoint(&mut self, now: f64, id: u8) {
        let Some(v) = self.vehicles.get_mut(&id) else {
            return;
        };
        if v.autopilot != Autopilot::Px4 {
            return;
        }
        let since = match v.stream {
            Some((since, last)) if now - last <= PX4_STREAM_GAP => since,
            _ => now,
        };
        v.stream = Some((since, now));
    }

    /// The leader became fresh (`true`) or lost/stale (`false`) at `now`: stock vehicles are
    /// held ([`HoldCause::Leader`]) while it is lost, and released when it is fresh again.
    pub fn leader(&mut self, now: f64, fresh: bool) {
        let stock: Vec<u8> = self
            .vehicles
            .iter()
            .filter(|(_, v)| v.stock())
            .filter(|(_, v)| {
                fresh
                    || matches!(
                        v.phase,
                        Phase::Ready
                            | Phase::Commanding
                            | Phase::NoAnswer
                            | Phase::PreArm
                            | Phase::Held
                    )
            })
            .map(|(id, _)| *id)
            .collect();
        for id in stock {
            if fresh {
                self.release(now, id, HoldCause::Leader);
            } else {
                self.hold(now, id, HoldCause::Leader);
            }
        }
    }

    /// Holds vehicle `id` for `cause` at `now`: HOLD is sent (retried until acknowledged or
    /// shown by its heartbeat) and it gets no setpoints until every cause is released. A
    /// vehicle not heard yet is held from its first heartbeat; one refused or in the exit is
    /// left alone. Returns false if `cause` held it already (or it is not a vehicle here).
    pub fn hold(&mut self, now: f64, id: u8, cause: HoldCause) -> bool {
        if self.exit_deadline.is_some() {
            return false;
        }
        let Some(v) = self.vehicles.get_mut(&id) else {
            return false;
        };
        if !v.holds.insert(cause) {
            return false;
        }
        if !matches!(v.phase, Phase::Held | Phase::Waiting | Phase::Refused) {
            v.enter_held(now);
        }
        self.events.push((now, id, CommandEvent::Held(cause)));
        true
    }

    /// Releases `cause`'s hold of vehicle `id` at `now`; once no cause holds it, it is
    /// commanded back into its mode (and armed, if it was disarmed). Returns false if `cause`
    /// did not hold it.
    pub fn release(&mut self, now: f64, id: u8, cause: HoldCause) -> bool {
        if self.exit_deadline.is_some() {
            return false;
        }
        let Some(v) = self.vehicles.get_mut(&id) else {
            return false;
        };
        if !v.holds.remove(&cause) {
            return false;
        }
        let event = if !v.holds.is_empty() {
            CommandEvent::Released(cause)
        } else if v.phase == Phase::Held {
            v.leave_held(now);
            CommandEvent::Resumed(cause)
        } else {
            CommandEvent::Released(cause)
        };
        self.events.push((now, id, event));
        true
    }

    /// The operator's disarm of vehicle `id` at `now`: held ([`HoldCause::Operator`]) and
    /// disarmed (`MAV_CMD_COMPONENT_ARM_DISARM` 0, retried until acknowledged or shown). The
    /// release of the hold arms it again.
    pub fn disarm(&mut self, now: f64, id: u8) {
        self.hold(now, id, HoldCause::Operator);
        if let Some(v) = self.vehicles.get_mut(&id) {
            if v.phase == Phase::Held && v.disarm.is_none() {
                v.disarm = Some(false);
                v.next_try = Some(now);
            }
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

    /// True when no vehicle is still being commanded: each is ready, refused, unconfirmed,
    /// held for the leader, or in an operator's hands. A silent vehicle is not settled (it
    /// may still answer).
    pub fn settled(&self) -> bool {
        self.vehicles.values().all(|v| v.phase_settled())
    }

    /// True when no stock vehicle that was heard is still booting or being commanded (ours
    /// are made ready within a round trip and need no wait; one never heard is the wait for
    /// vehicles' business): the formation may begin without leaving a stock follower behind.
    pub fn stock_settled(&self) -> bool {
        self.vehicles
            .values()
            .filter(|v| v.stock() && v.status.is_some())
            .all(|v| v.phase_settled())
    }

    /// How long a stock vehicle's "not now" answers are tried again [s].
    pub fn arm_timeout(&self) -> f64 {
        self.arm_timeout
    }

    /// Sets how long a stock vehicle's "not now" answers are tried again [s] (default
    /// [`ARM_TIMEOUT`]).
    pub fn set_arm_timeout(&mut self, seconds: f64) {
        self.arm_timeout = seconds.max(0.0);
    }

    /// A STATUSTEXT from `id` at `now`: while a stock vehicle is commanded, a warning or an
    /// arming-check text is the reason it gives ([`is_reason`]); one that will not pass by
    /// waiting ends a "not now" phase as a refusal.
    pub fn on_text(&mut self, now: f64, id: u8, severity: proto::dialect::MavSeverity, text: &str) {
        let Some(v) = self.vehicles.get_mut(&id) else {
            return;
        };
        if !v.stock()
            || self.exit_deadline.is_some()
            || !matches!(v.phase, Phase::Commanding | Phase::NoAnswer | Phase::PreArm)
            || !is_reason(severity, text)
        {
            return;
        }
        let text = text.trim().to_string();
        if v.reason.as_deref() == Some(text.as_str()) {
            return;
        }
        v.reason = Some(text.clone());
        // Each reason is logged once a session: the firmware says it again at every try.
        if v.phase != Phase::PreArm || v.reasons_seen.contains(&text) {
            return;
        }
        if v.reasons_seen.len() < MAX_REASONS {
            v.reasons_seen.push(text.clone());
        }
        // The command whose "not now" this text explains: the last one so answered (not an
        // ACCEPTED that came in between, for the other command of the pair).
        let (order, result) = v
            .last_not_now
            .map_or((v.not_now_order(), "FAILED"), |a| (a.order, a.result));
        if will_not_pass(&text) {
            v.refuse();
            self.events
                .push((now, id, CommandEvent::WillNotPass(order, result, text)));
        } else {
            self.events
                .push((now, id, CommandEvent::NotYet(order, result, Some(text))));
        }
    }

    /// A heartbeat from `id` with `status` at `now`. The first one starts its session; one
    /// that already shows it armed in FORMATION (a ground station that restarted while the
    /// fleet ran) needs no command.
    pub fn on_heartbeat(&mut self, now: f64, id: u8, status: impl Into<Status>) {
        let status = status.into();
        let Some(v) = self.vehicles.get_mut(&id) else {
            return;
        };
        v.status = Some(status);
        if v.phase == Phase::Waiting && status.initialising() {
            // Still booting: a mode set now would not stick. Commanded once it booted.
            return;
        }
        if v.phase == Phase::Waiting && self.exit_deadline.is_none() {
            v.start_session(now);
            let c = v.confirmed();
            if c == [true; 2] {
                v.accepted = [true; 2];
            } else if v.stock() && c[1] {
                // Already armed (a pilot armed it): only the mode to ask for.
                v.accepted[1] = true;
            }
            if !v.holds.is_empty() {
                // Held before it was heard (the operator held every vehicle).
                v.enter_held(now);
            }
        }
        if v.phase == Phase::Held && v.disarm == Some(false) && !status.armed() {
            v.disarm = Some(true);
            self.events
                .push((now, id, CommandEvent::Disarmed("shown by its heartbeat")));
        }
        let formed = status.armed() && status.following();
        let confirmed = v.confirmed();
        if self.exit_deadline.is_some()
            && v.exit == Some(ExitResult::Pending)
            && status.holding()
            && !v.held_before_exit
        {
            // The exit's HOLD took, whatever became of its answer (lost, or an ACK with
            // another command id): the heartbeat shows the change.
            v.exit = Some(ExitResult::Accepted);
            v.next_try = None;
            self.events
                .push((now, id, CommandEvent::Exit(ExitResult::Accepted)));
        }
        if self.exit_deadline.is_none()
            && confirmed == [true; 2]
            && matches!(v.phase, Phase::Commanding | Phase::NoAnswer | Phase::PreArm)
        {
            // Armed in the mode asked for, as the heartbeat shows: done, whatever became of
            // the ACKs (a firmware that answers with another command id, or an ACK lost).
            v.accepted = [true; 2];
        }
        for (i, c) in confirmed.iter().enumerate() {
            if v.accepted[i] && *c {
                v.shown[i] = true;
            }
        }
        if v.stock()
            && self.exit_deadline.is_none()
            && matches!(v.phase, Phase::Commanding | Phase::NoAnswer | Phase::PreArm)
            && v.accepted[0]
            && v.shown[0]
            && !confirmed[0]
            && !confirmed[1]
        {
            // Accepted and shown, then left before it was armed: the firmware changed its mode
            // itself (ArduPilot sets its mode from the RC switch or INITIAL_MODE once it
            // booted). Asked again.
            v.accepted[0] = false;
            v.accepted_at[0] = None;
            v.shown[0] = false;
            v.next_try = Some(now);
            self.events.push((now, id, CommandEvent::ModeLost(status)));
        }
        let event = match v.phase {
            Phase::Ready if !formed && self.exit_deadline.is_none() => {
                v.phase = Phase::Operator;
                Some(CommandEvent::Operator(status))
            }
            Phase::Operator | Phase::Unconfirmed if formed => {
                v.phase = Phase::Ready;
                v.next_try = None;
                Some(if v.stock() {
                    CommandEvent::HandedBack
                } else {
                    CommandEvent::Rejoined
                })
            }
            _ => v.check_ready(now),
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
            if !v.holds.is_empty() {
                v.enter_held(now);
            }
        }
    }

    /// A COMMAND_ACK from `id` for `command` with `result`, addressed to us.
    pub fn on_ack(&mut self, now: f64, id: u8, command: MavCmd, result: MavResult) {
        let Some(v) = self.vehicles.get_mut(&id) else {
            return;
        };
        let holding = self.exit_deadline.is_some() || v.phase == Phase::Held;
        let order = match (command, holding) {
            (MavCmd::MAV_CMD_DO_SET_MODE, true) => Order::Hold,
            (MavCmd::MAV_CMD_DO_SET_MODE, false) => Order::follow(v.autopilot),
            (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, false) => Order::Arm,
            (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, true) if v.disarm == Some(false) => {
                Order::Disarm
            }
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
        let event = if order == Order::Disarm {
            // Accepted, it is done; refused, it is reported and not tried again (the vehicle
            // stays held either way).
            v.disarm = accepted.then_some(true);
            Some(if accepted {
                CommandEvent::Disarmed(result_name(result))
            } else {
                CommandEvent::Refused(order, result_name(result))
            })
        } else if order == Order::Hold && self.exit_deadline.is_none() {
            // The HOLD of a held vehicle: a refusal is reported, the vehicle stays held (it
            // gets no setpoints either way).
            v.hold_accepted |= accepted;
            if accepted {
                if v.hold_pending().is_empty() {
                    v.next_try = None;
                }
                None
            } else {
                Some(CommandEvent::Refused(order, result_name(result)))
            }
        } else if order == Order::Hold {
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
        } else if !matches!(v.phase, Phase::Commanding | Phase::NoAnswer | Phase::PreArm) {
            None
        } else if accepted {
            let i = (order == Order::Arm) as usize;
            if v.stock() && !v.accepted[i] {
                v.accepted_at[i] = Some(now);
                if i == 0 {
                    // The arm follows at once.
                    v.next_try = Some(now);
                }
            }
            v.accepted[i] = true;
            v.check_ready(now)
        } else if v.stock()
            && matches!(
                result,
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED | MavResult::MAV_RESULT_FAILED
            )
        {
            // "Not now": ArduPilot answers an arming its checks refuse FAILED (with the
            // reason in a STATUSTEXT just before), PX4 TEMPORARILY_REJECTED. Tried again
            // until the arming timeout, unless the reason says it will not pass.
            v.rejected += 1;
            v.last_not_now = v.last_result;
            let since = *v.not_ready_since.get_or_insert(now);
            let reason = v.reason.clone();
            if reason.as_deref().is_some_and(will_not_pass) {
                v.refuse();
                Some(CommandEvent::WillNotPass(
                    order,
                    result_name(result),
                    reason.unwrap_or_default(),
                ))
            } else if now - since >= self.arm_timeout {
                v.refuse();
                Some(CommandEvent::TimedOut(order, now - since, reason))
            } else {
                v.refusal = Some(Refusal::PreArm);
                let first = v.phase != Phase::PreArm;
                v.phase = Phase::PreArm;
                if let Some(r) = &reason {
                    if first && v.reasons_seen.len() < MAX_REASONS {
                        v.reasons_seen.push(r.clone());
                    }
                }
                if v.next_try.is_none() {
                    v.next_try = Some(now + v.retry.max(PREARM_RETRY));
                }
                first.then(|| CommandEvent::NotYet(order, result_name(result), reason))
            }
        } else if v.accepted[(order == Order::Arm) as usize] {
            // A refusal of what was already accepted: a stray or late answer (a retry's,
            // another tool's), not this session's verdict. Kept as the last answer only.
            None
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
        earliest(
            self.vehicles
                .values()
                .filter_map(|v| v.next_try)
                .chain(self.exit_deadline),
        )
    }

    /// The commands due at `now`, as (target system id, COMMAND_LONG).
    pub fn poll(&mut self, now: f64) -> Vec<(u8, MavMessage)> {
        let mut out = Vec::new();
        let exiting = self.exit_deadline.is_some();
        for (&id, v) in &mut self.vehicles {
            if !due(&mut v.next_try, now, v.retry) {
                continue;
            }
            if exiting || v.phase == Phase::Held {
                // The exit's HOLD until answered; a held vehicle's HOLD (and the operator's
                // disarm) until acknowledged or shown by the heartbeat.
                let (orders, tries) = if exiting {
                    let pending = v.exit == Some(ExitResult::Pending);
                    (
                        if pending {
                            vec![Order::Hold]
                        } else {
                            Vec::new()
                        },
                        &mut v.exit_attempts,
                    )
                } else {
                    (v.hold_pending(), &mut v.attempts)
                };
                if orders.is_empty() {
                    v.next_try = None;
                    continue;
                }
                let confirmation = count_try(tries);
                for order in orders {
                    out.push((id, order.command(v.autopilot, id, confirmation)));
                    v.sent += 1;
                }
                continue;
            }
            if !matches!(v.phase, Phase::Commanding | Phase::NoAnswer | Phase::PreArm) {
                v.next_try = None;
                continue;
            }
            if v.phase == Phase::PreArm {
                let since = v.not_ready_since.unwrap_or(now);
                if now - since >= self.arm_timeout {
                    v.refuse();
                    let order = v.last_result.map_or(v.not_now_order(), |a| a.order);
                    let e = CommandEvent::TimedOut(order, now - since, v.reason.clone());
                    self.events.push((now, id, e));
                    continue;
                }
                // The next try waits at least PREARM_RETRY, whatever the retry period.
                let wait = v.retry.max(PREARM_RETRY);
                v.next_try = Some(now + wait);
            }
            if v.stock() {
                if let Some(order) = v.unconfirmed(now) {
                    v.phase = Phase::Unconfirmed;
                    v.next_try = None;
                    self.events
                        .push((now, id, CommandEvent::Unconfirmed(order)));
                    continue;
                }
            }
            let orders = if v.stock() {
                match v.stock_orders(now) {
                    Some(o) => o,
                    None => continue,
                }
            } else {
                // Each command until accepted and seen in the heartbeat: an ACK can be lost,
                // a heartbeat tells the truth.
                let confirmed = v.confirmed();
                [Order::Formation, Order::Arm]
                    .into_iter()
                    .enumerate()
                    .filter(|&(i, _)| !(v.accepted[i] && confirmed[i]))
                    .map(|(_, o)| o)
                    .collect()
            };
            if let Some(d) = v.unconfirmed_deadline() {
                v.next_try = v.next_try.map(|t| t.min(d));
            }
            if orders.is_empty() {
                continue;
            }
            let confirmation = count_try(&mut v.attempts);
            for order in orders {
                out.push((id, order.command(v.autopilot, id, confirmation)));
                v.sent += 1;
            }
            if v.attempts == NO_ANSWER_AFTER && !v.answered {
                v.phase = Phase::NoAnswer;
                self.events
                    .push((now, id, CommandEvent::NoAnswer(NO_ANSWER_AFTER)));
            }
        }
        if self.exit_deadline.is_some_and(|d| d <= now) {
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
            if v.stock() && v.phase == Phase::Operator {
                // A pilot drives it: a HOLD now would take it from their hands.
                v.next_try = None;
                continue;
            }
            v.exit = Some(ExitResult::Pending);
            v.held_before_exit = v.status.is_some_and(|s| s.holding());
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
    use proto::autopilot::{ardupilot_rover, px4};
    use proto::contract::VehicleMode;
    use proto::contract::{FlightMode, StockStatus, VehicleStatus};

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
    fn what_the_heartbeat_shows_settles_a_command_whatever_became_of_its_answer() {
        let mut c = commander();
        c.on_heartbeat(0.0, 2, DISARMED_HOLD);
        c.poll(0.0);
        // ACKs for another command id (a firmware's quirk) are not this one's answer...
        c.on_ack(0.1, 2, MavCmd::MAV_CMD_REQUEST_MESSAGE, OK);
        assert_eq!(c.vehicles()[&2].phase, Phase::Commanding);
        // ...but the heartbeat showing it armed in FORMATION is: ready.
        c.on_heartbeat(0.5, 2, VehicleStatus::formation(VehicleMode::Tracking));
        assert_eq!(c.vehicles()[&2].phase, Phase::Ready);
        // A stray DENIED for what was accepted does not undo it.
        c.on_ack(0.6, 2, MODE, DENIED);
        assert_eq!(c.vehicles()[&2].phase, Phase::Ready);
        // The exit's HOLD unanswered but shown in the heartbeat: accepted, not NO ANSWER.
        c.take_events();
        c.begin_exit(10.0);
        c.poll(10.0);
        c.on_heartbeat(
            10.3,
            2,
            VehicleStatus::new(FlightMode::Hold, true, VehicleMode::Holding),
        );
        assert_eq!(c.vehicles()[&2].exit, Some(ExitResult::Accepted));
        assert!(c
            .take_events()
            .contains(&(10.3, 2, CommandEvent::Exit(ExitResult::Accepted))));
    }

    #[test]
    fn a_firmwares_reason_explains_its_last_not_now_not_an_acceptance_in_between() {
        // ArduPilot: the arm FAILED, then the mode asked again ACCEPTED, then the reason.
        let mut c = Commander::with_autopilots([(2, 0.0, Autopilot::ArdupilotRover)]);
        let manual = StockStatus {
            autopilot: Autopilot::ArdupilotRover,
            custom_mode: 0,
            armed: false,
        };
        c.on_heartbeat(0.0, 2, manual);
        c.poll(0.0);
        c.on_ack(0.05, 2, MODE, OK);
        c.poll(0.05);
        c.on_ack(0.1, 2, ARM, MavResult::MAV_RESULT_FAILED);
        c.on_ack(0.1, 2, MODE, OK);
        c.on_text(
            0.1,
            2,
            proto::dialect::MavSeverity::MAV_SEVERITY_CRITICAL,
            "Arm: WP_SPEED too low",
        );
        let events = c.take_events();
        assert!(
            events.contains(&(
                0.1,
                2,
                CommandEvent::WillNotPass(Order::Arm, "FAILED", "Arm: WP_SPEED too low".into())
            )),
            "{events:?}"
        );
        assert_eq!(c.vehicles()[&2].phase, Phase::Refused);
    }

    #[test]
    fn a_stray_refusal_while_commanding_something_else_accepted_is_kept_as_an_answer_only() {
        let mut c = commander();
        c.on_heartbeat(0.0, 2, DISARMED_HOLD);
        c.poll(0.0);
        c.on_ack(0.1, 2, MODE, OK);
        c.on_ack(0.2, 2, MODE, DENIED);
        let v = &c.vehicles()[&2];
        assert_eq!(v.phase, Phase::Commanding, "not refused for the session");
        assert_eq!(
            v.last_result,
            Some(Answer {
                order: Order::Formation,
                result: "DENIED"
            })
        );
        // A refusal of what was not yet accepted is still a refusal.
        c.on_ack(0.3, 2, ARM, DENIED);
        assert_eq!(c.vehicles()[&2].phase, Phase::Refused);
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
            .contains(&(t + 1.0, 2, CommandEvent::Operator(hold.into()))));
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

    fn stock(autopilot: Autopilot, mode: u32, armed: bool) -> StockStatus {
        StockStatus {
            autopilot,
            custom_mode: mode,
            armed,
        }
    }

    const AP: Autopilot = Autopilot::ArdupilotRover;
    const GUIDED: u32 = ardupilot_rover::GUIDED;
    const AP_HOLD: u32 = ardupilot_rover::HOLD;

    fn fleet() -> Commander {
        // 1 ours, 2 and 3 ArduPilot Rover, 4 PX4; 0.4 s links (retry 1.3 s).
        Commander::with_autopilots([
            (1, 0.4, Autopilot::Formation),
            (2, 0.4, AP),
            (3, 0.4, AP),
            (4, 0.4, Autopilot::Px4),
        ])
    }

    /// Brings ArduPilot vehicle `id` to ready at `t`.
    fn ready_ardupilot(c: &mut Commander, t: f64, id: u8) {
        c.on_heartbeat(t, id, stock(AP, AP_HOLD, false));
        c.poll(t);
        c.on_ack(t, id, MODE, OK);
        c.poll(t);
        c.on_ack(t, id, ARM, OK);
        c.on_heartbeat(t, id, stock(AP, GUIDED, true));
        assert_eq!(c.vehicles()[&id].phase, Phase::Ready);
    }

    #[test]
    fn ardupilot_is_put_in_guided_then_armed_and_gets_setpoints_only_when_ready() {
        let mut c = fleet();
        c.on_heartbeat(0.0, 1, DISARMED_HOLD);
        c.on_heartbeat(0.0, 2, stock(AP, AP_HOLD, false));
        // Ours: both at once, as before; ArduPilot: GUIDED (15) alone first.
        assert_eq!(
            orders(&c.poll(0.0)),
            vec![
                (1, MODE, 1.0, 15.0, 0),
                (1, ARM, 1.0, 0.0, 0),
                (2, MODE, 1.0, 15.0, 0)
            ]
        );
        assert!(c.setpoints(1), "ours always get setpoints");
        assert!(!c.setpoints(2), "not before it is ready");
        // The ACK sends the arm at once.
        c.on_ack(0.3, 2, MODE, OK);
        assert_eq!(c.next_deadline(), 0.3);
        assert_eq!(orders(&c.poll(0.3)), vec![(2, ARM, 1.0, 0.0, 1)]);
        c.on_ack(0.6, 2, ARM, OK);
        assert_eq!(
            c.vehicles()[&2].phase,
            Phase::Commanding,
            "not yet in the heartbeat"
        );
        c.on_heartbeat(1.0, 2, stock(AP, GUIDED, true));
        assert_eq!(c.vehicles()[&2].phase, Phase::Ready);
        assert!(c.setpoints(2));
        assert!(c
            .take_events()
            .contains(&(1.0, 2, CommandEvent::Following(2))));
        // Exit: HOLD is mode 4 for ArduPilot too.
        c.begin_exit(5.0);
        assert!(orders(&c.poll(5.0)).contains(&(2, MODE, 1.0, 4.0, 0)));
        assert!(!c.setpoints(2), "no stock setpoints once the exit began");
    }

    #[test]
    fn px4_streams_a_second_before_offboard_then_arms_and_holds_in_auto_loiter() {
        let mut c = Commander::with_autopilots([(4, 0.4, Autopilot::Px4)]);
        c.on_heartbeat(
            0.0,
            4,
            stock(Autopilot::Px4, px4::custom_mode(px4::MAIN_MANUAL, 0), false),
        );
        assert!(c.setpoints(4), "the pre-stream");
        assert!(c.poll(0.0).is_empty(), "no OFFBOARD before the stream");
        // Setpoints at 50 Hz from t = 0.1; one gap of 0.6 s (below 2 Hz) at t = 0.5 restarts it.
        let mut t = 0.1;
        let mut sent_at = None;
        while t < 3.0 {
            if !(0.5..1.1).contains(&t) {
                c.on_setpoint(t, 4);
            }
            for (id, m) in c.poll(t) {
                assert_eq!(id, 4);
                if let MavMessage::COMMAND_LONG(d) = m {
                    if d.command == MODE && sent_at.is_none() {
                        assert_eq!((d.param1, d.param2, d.param3), (1.0, 6.0, 0.0));
                        sent_at = Some(t);
                    }
                }
            }
            t += 0.02;
        }
        // The stream restarted at 1.1 s: OFFBOARD at 1.1 + 1.2 s, not at 0.1 + 1.2 s.
        let at = sent_at.expect("OFFBOARD was asked for");
        assert!((at - 2.3).abs() < 0.03, "OFFBOARD at {at}");
        c.on_ack(at + 0.8, 4, MODE, OK);
        assert_eq!(orders(&c.poll(at + 0.8)), vec![(4, ARM, 1.0, 0.0, 1)]);
        c.on_ack(at + 1.6, 4, ARM, OK);
        c.on_heartbeat(
            at + 1.7,
            4,
            stock(Autopilot::Px4, px4::custom_mode(6, 0), true),
        );
        assert_eq!(c.vehicles()[&4].phase, Phase::Ready);
        c.begin_exit(10.0);
        assert_eq!(orders(&c.poll(10.0)), vec![(4, MODE, 1.0, 4.0, 0)]);
        let hold = match &c.poll(11.3)[..] {
            [(_, MavMessage::COMMAND_LONG(d))] => d.param3,
            other => panic!("{other:?}"),
        };
        assert_eq!(hold, 3.0, "AUTO.LOITER: main 4, sub 3");
    }

    #[test]
    fn a_stock_refusal_is_reported_and_the_others_go_on() {
        let mut c = fleet();
        c.on_heartbeat(0.0, 2, stock(AP, AP_HOLD, false));
        c.on_heartbeat(0.0, 3, stock(AP, AP_HOLD, false));
        c.poll(0.0);
        c.on_ack(0.1, 2, MODE, OK);
        c.on_ack(0.1, 3, MODE, OK);
        c.poll(0.1);
        c.on_ack(0.2, 2, ARM, DENIED);
        c.on_ack(0.2, 3, ARM, OK);
        c.on_heartbeat(1.0, 2, stock(AP, GUIDED, false));
        c.on_heartbeat(1.0, 3, stock(AP, GUIDED, true));
        assert_eq!(c.vehicles()[&2].phase, Phase::Refused);
        assert_eq!(c.vehicles()[&3].phase, Phase::Ready);
        assert!(!c.setpoints(2) && c.setpoints(3));
        assert!(c
            .take_events()
            .contains(&(0.2, 2, CommandEvent::Refused(Order::Arm, "DENIED"))));
        assert!(c.poll(20.0).iter().all(|(id, _)| *id != 2), "not retried");
    }

    #[test]
    fn acknowledged_but_never_shown_is_unconfirmed_until_the_heartbeat_shows_it() {
        let mut c = fleet();
        c.on_heartbeat(0.0, 2, stock(AP, AP_HOLD, false));
        c.poll(0.0);
        c.on_ack(0.1, 2, MODE, OK);
        // The heartbeat keeps saying HOLD: given up 3 s + the retry period after the ACK.
        let mut t = 0.1;
        while t < 6.0 {
            c.on_heartbeat(t, 2, stock(AP, AP_HOLD, false));
            for (_, m) in c.poll(t) {
                if let MavMessage::COMMAND_LONG(d) = m {
                    if d.command == ARM {
                        c.on_ack(t, 2, ARM, OK);
                    }
                }
            }
            t += 0.1;
        }
        let v = &c.vehicles()[&2];
        assert_eq!(v.phase, Phase::Unconfirmed, "{v:?}");
        assert!(!c.setpoints(2));
        let events = c.take_events();
        let at = events
            .iter()
            .find_map(|e| (e.2 == CommandEvent::Unconfirmed(Order::Guided)).then_some(e.0))
            .expect("reported");
        assert!((4.4..4.6).contains(&at), "reported at {at}");
        assert!(c.poll(30.0).is_empty(), "no longer commanded");
        // Someone puts it in GUIDED and arms it: handed back.
        c.on_heartbeat(31.0, 2, stock(AP, GUIDED, true));
        assert_eq!(c.vehicles()[&2].phase, Phase::Ready);
        assert!(c.setpoints(2));
        assert_eq!(c.take_events(), vec![(31.0, 2, CommandEvent::HandedBack)]);
    }

    #[test]
    fn a_pilot_takeover_stops_the_setpoints_until_it_is_handed_back() {
        let mut c = fleet();
        ready_ardupilot(&mut c, 0.0, 2);
        c.take_events();
        let manual = stock(AP, ardupilot_rover::MANUAL, true);
        c.on_heartbeat(5.0, 2, manual);
        assert_eq!(c.vehicles()[&2].phase, Phase::Operator);
        assert!(!c.setpoints(2));
        assert!(c.poll(10.0).is_empty(), "not fought");
        c.on_heartbeat(12.0, 2, stock(AP, GUIDED, true));
        assert!(c.setpoints(2));
        assert_eq!(
            c.take_events(),
            vec![
                (5.0, 2, CommandEvent::Operator(manual.into())),
                (12.0, 2, CommandEvent::HandedBack)
            ]
        );
        // A pilot who has it at the exit keeps it: no HOLD for them.
        c.on_heartbeat(13.0, 2, manual);
        c.begin_exit(14.0);
        assert!(c.poll(14.0).iter().all(|(id, _)| *id != 2));
        assert_eq!(c.vehicles()[&2].exit, None);
    }

    #[test]
    fn a_lost_leader_holds_stock_vehicles_and_a_fresh_one_resumes_them() {
        let mut c = fleet();
        c.on_heartbeat(0.0, 1, VehicleStatus::formation(VehicleMode::Tracking));
        ready_ardupilot(&mut c, 0.0, 2);
        c.take_events();
        c.leader(3.0, false);
        assert_eq!(c.vehicles()[&2].phase, Phase::Held);
        assert!(!c.setpoints(2));
        assert!(c.setpoints(1), "ours coast and hold by themselves");
        assert_eq!(orders(&c.poll(3.0)), vec![(2, MODE, 1.0, 4.0, 0)]);
        // The HOLD shown by the heartbeat is not a takeover.
        c.on_heartbeat(3.5, 2, stock(AP, AP_HOLD, true));
        assert_eq!(c.vehicles()[&2].phase, Phase::Held);
        c.on_ack(3.6, 2, MODE, OK);
        assert!(c.poll(10.0).is_empty(), "held: nothing more to send");
        c.leader(11.0, true);
        // Still armed: GUIDED only.
        assert_eq!(orders(&c.poll(11.0)), vec![(2, MODE, 1.0, 15.0, 0)]);
        c.on_ack(11.2, 2, MODE, OK);
        c.on_heartbeat(11.5, 2, stock(AP, GUIDED, true));
        assert_eq!(c.vehicles()[&2].phase, Phase::Ready);
        let events: Vec<_> = c.take_events().into_iter().map(|e| e.2).collect();
        assert_eq!(
            events,
            vec![
                CommandEvent::Held(HoldCause::Leader),
                CommandEvent::Resumed(HoldCause::Leader),
                CommandEvent::Following(1)
            ]
        );
    }

    #[test]
    fn an_operator_hold_stops_our_setpoints_until_released_and_causes_add_up() {
        let mut c = commander();
        c.on_heartbeat(0.0, 2, DISARMED_HOLD);
        c.poll(0.0);
        c.on_ack(0.1, 2, MODE, OK);
        c.on_ack(0.1, 2, ARM, OK);
        c.on_heartbeat(0.2, 2, VehicleStatus::formation(VehicleMode::Tracking));
        assert!(c.setpoints(2));
        c.take_events();
        // Held by the operator: HOLD sent at once, no setpoints, retried until shown.
        assert!(c.hold(1.0, 2, HoldCause::Operator));
        assert!(
            !c.hold(1.0, 2, HoldCause::Operator),
            "already held for that"
        );
        assert!(!c.setpoints(2));
        assert_eq!(orders(&c.poll(1.0)), vec![(2, MODE, 1.0, 4.0, 0)]);
        c.on_heartbeat(
            1.5,
            2,
            VehicleStatus::new(FlightMode::Hold, true, VehicleMode::Holding),
        );
        assert!(c.poll(5.0).is_empty(), "shown holding: nothing more");
        // A second cause: releasing the first does not resume it.
        assert!(c.hold(6.0, 2, HoldCause::Separation));
        assert!(c.release(7.0, 2, HoldCause::Operator));
        assert!(
            !c.release(7.0, 2, HoldCause::Operator),
            "no longer held for that"
        );
        assert_eq!(c.vehicles()[&2].phase, Phase::Held);
        assert!(c.release(8.0, 2, HoldCause::Separation));
        // Still armed: only the mode is asked for, and setpoints flow while it is commanded.
        assert!(c.setpoints(2));
        assert_eq!(orders(&c.poll(8.0)), vec![(2, MODE, 1.0, 15.0, 0)]);
        c.on_ack(8.1, 2, MODE, OK);
        c.on_heartbeat(8.2, 2, VehicleStatus::formation(VehicleMode::Tracking));
        assert_eq!(c.vehicles()[&2].phase, Phase::Ready);
        let events: Vec<_> = c.take_events().into_iter().map(|e| e.2).collect();
        assert_eq!(
            events,
            vec![
                CommandEvent::Held(HoldCause::Operator),
                CommandEvent::Held(HoldCause::Separation),
                CommandEvent::Released(HoldCause::Operator),
                CommandEvent::Resumed(HoldCause::Separation),
                CommandEvent::Ready(1)
            ]
        );
    }

    #[test]
    fn the_operators_disarm_holds_disarms_and_a_release_arms_again() {
        let mut c = fleet();
        c.on_heartbeat(0.0, 2, stock(AP, GUIDED, true));
        c.poll(0.0);
        c.on_ack(0.1, 2, MODE, OK);
        assert_eq!(c.vehicles()[&2].phase, Phase::Ready);
        c.take_events();
        c.disarm(1.0, 2);
        assert_eq!(
            orders(&c.poll(1.0)),
            vec![(2, MODE, 1.0, 4.0, 0), (2, ARM, 0.0, 0.0, 0)]
        );
        // HOLD acknowledged, the disarm not yet: it alone is tried again.
        c.on_ack(1.1, 2, MODE, OK);
        let retry = c.next_deadline();
        assert_eq!(orders(&c.poll(retry)), vec![(2, ARM, 0.0, 0.0, 1)]);
        c.on_ack(retry + 0.1, 2, ARM, OK);
        c.on_heartbeat(retry + 0.2, 2, stock(AP, AP_HOLD, false));
        assert!(c.poll(retry + 10.0).is_empty());
        // Released: mode and arm again, as a new try of the handshake.
        c.release(20.0, 2, HoldCause::Operator);
        assert_eq!(orders(&c.poll(20.0)), vec![(2, MODE, 1.0, 15.0, 0)]);
        c.on_ack(20.1, 2, MODE, OK);
        assert_eq!(orders(&c.poll(20.1)), vec![(2, ARM, 1.0, 0.0, 1)]);
        let events: Vec<_> = c.take_events().into_iter().map(|e| e.2).collect();
        assert_eq!(
            events,
            vec![
                CommandEvent::Held(HoldCause::Operator),
                CommandEvent::Disarmed("ACCEPTED"),
                CommandEvent::Resumed(HoldCause::Operator),
            ]
        );
    }

    #[test]
    fn a_vehicle_held_before_it_is_heard_is_held_from_its_first_heartbeat() {
        let mut c = commander();
        assert!(c.hold(0.0, 2, HoldCause::Operator));
        assert_eq!(c.vehicles()[&2].phase, Phase::Waiting);
        c.on_heartbeat(0.5, 2, DISARMED_HOLD);
        assert_eq!(c.vehicles()[&2].phase, Phase::Held);
        assert!(
            c.poll(0.5).is_empty(),
            "already in HOLD, disarmed: nothing to send"
        );
        assert!(!c.setpoints(2));
    }

    #[test]
    fn a_not_now_answer_is_tried_again_until_the_arming_timeout() {
        use MavResult::MAV_RESULT_TEMPORARILY_REJECTED as LATER;
        let mut c = fleet();
        c.set_arm_timeout(10.0);
        c.on_heartbeat(0.0, 2, stock(AP, AP_HOLD, false));
        c.on_heartbeat(0.0, 3, stock(AP, AP_HOLD, false));
        c.poll(0.0);
        // Vehicle 2: rejected once, accepted on the retry.
        c.on_ack(0.1, 2, MODE, LATER);
        assert_eq!(c.vehicles()[&2].phase, Phase::PreArm);
        assert_eq!(c.vehicles()[&2].refusal, Some(Refusal::PreArm));
        assert_eq!(orders(&c.poll(1.3))[0], (2, MODE, 1.0, 15.0, 1));
        c.on_ack(1.4, 2, MODE, OK);
        assert_eq!(orders(&c.poll(1.41)), vec![(2, ARM, 1.0, 0.0, 2)]);
        // Vehicle 3: "not now" for longer than the timeout: tried all along, then refused.
        // (Its tries at 0 and 1.3 s went unanswered: the polls above.)
        let mut tries = 0;
        let mut t = 1.5;
        while t < 14.0 {
            for (id, m) in c.poll(t) {
                if let (3, MavMessage::COMMAND_LONG(d)) = (id, m) {
                    assert_eq!(d.command, MODE);
                    tries += 1;
                    c.on_ack(t, 3, MODE, LATER);
                }
            }
            t += 0.05;
        }
        assert_eq!(c.vehicles()[&3].phase, Phase::Refused);
        assert_eq!(c.vehicles()[&3].refusal, Some(Refusal::WillNotPass));
        // Every 1.3 s (its retry period) over the 10 s.
        assert!((7..=9).contains(&tries), "{tries} tries");
        let events: Vec<_> = c
            .take_events()
            .into_iter()
            .filter(|e| e.1 == 3)
            .map(|e| e.2)
            .collect();
        assert!(
            matches!(
                &events[..],
                [CommandEvent::NotYet(Order::Guided, "TEMPORARILY_REJECTED", None), CommandEvent::TimedOut(Order::Guided, s, None)] if *s >= 10.0
            ),
            "{events:?}"
        );
        assert!(c.poll(30.0).iter().all(|(id, _)| *id != 3), "not retried");
        // Ours keep today's rule: the first one is a refusal.
        c.on_heartbeat(0.0, 1, DISARMED_HOLD);
        c.poll(3.0);
        c.on_ack(3.1, 1, MODE, LATER);
        assert_eq!(c.vehicles()[&1].phase, Phase::Refused);
    }

    #[test]
    fn the_firmwares_reason_is_kept_and_one_that_will_not_pass_ends_the_tries() {
        use proto::dialect::MavSeverity::{
            MAV_SEVERITY_CRITICAL as CRIT, MAV_SEVERITY_INFO as INFO,
        };
        use MavResult::MAV_RESULT_FAILED as FAILED;
        let mut c = fleet();
        for id in [2, 3] {
            c.on_heartbeat(0.0, id, stock(AP, AP_HOLD, false));
        }
        c.poll(0.0);
        c.on_ack(0.1, 2, MODE, OK);
        c.on_ack(0.1, 3, MODE, OK);
        c.poll(0.1);
        // Vehicle 2: its EKF is not ready; the text comes just before the ACK.
        let ekf = "Arm: AHRS: not using configured AHRS type";
        c.on_text(0.2, 2, INFO, "EKF3 IMU0 initialised");
        assert_eq!(c.vehicles()[&2].reason, None, "not a reason");
        c.on_text(0.2, 2, CRIT, ekf);
        c.on_ack(0.2, 2, ARM, FAILED);
        let v = &c.vehicles()[&2];
        assert_eq!((v.phase, v.reason.as_deref()), (Phase::PreArm, Some(ekf)));
        assert_eq!(v.not_ready_since, Some(0.2));
        assert!(!c.stock_settled(), "still arming");
        // Vehicle 3: a parameter the firmware will not arm with.
        let speed = "Arm: WP_SPEED too low";
        assert!(will_not_pass(speed) && !will_not_pass(ekf));
        c.on_text(0.2, 3, CRIT, speed);
        c.on_ack(0.2, 3, ARM, FAILED);
        let v = &c.vehicles()[&3];
        assert_eq!(
            (v.phase, v.refusal),
            (Phase::Refused, Some(Refusal::WillNotPass))
        );
        // Vehicle 2 is tried again after its retry period (the arm went at 0.1, 1.3 s
        // period); armed once its checks pass.
        assert!(c.poll(1.3).is_empty());
        assert_eq!(orders(&c.poll(1.41)), vec![(2, ARM, 1.0, 0.0, 2)]);
        c.on_ack(1.6, 2, ARM, OK);
        c.on_heartbeat(1.7, 2, stock(AP, GUIDED, true));
        assert_eq!(c.vehicles()[&2].phase, Phase::Ready);
        assert_eq!(c.vehicles()[&2].ready_at, Some(1.7));
        assert!(c.stock_settled());
        let events: Vec<_> = c.take_events().into_iter().map(|e| (e.1, e.2)).collect();
        assert!(events.contains(&(
            2,
            CommandEvent::NotYet(Order::Arm, "FAILED", Some(ekf.into()))
        )));
        assert!(events.contains(&(
            3,
            CommandEvent::WillNotPass(Order::Arm, "FAILED", speed.into())
        )));
        assert!(c.poll(20.0).iter().all(|(id, _)| *id != 3), "not retried");
        // A reason that comes after the ACK (the link reordered them) ends it too.
        let mut c = fleet();
        c.on_heartbeat(0.0, 2, stock(AP, AP_HOLD, false));
        c.poll(0.0);
        c.on_ack(0.1, 2, MODE, OK);
        c.poll(0.1);
        c.on_ack(0.2, 2, ARM, FAILED);
        assert_eq!(c.vehicles()[&2].phase, Phase::PreArm);
        c.on_text(0.3, 2, CRIT, "PreArm: 3D Accel calibration needed");
        assert_eq!(c.vehicles()[&2].phase, Phase::Refused);
    }
}
