//! The networked ground station as a pure core: fleet bookkeeping (heartbeats, link state,
//! message rates, measured round-trip delay, latest telemetry per system id), the formation
//! loop at the setpoint rate (leader estimate, prediction, one setpoint per vehicle), and the
//! metrics and trace of the run, computed from telemetry as it arrives. Messages come in with
//! the time they arrived (`handle_message(now, ..)`), outgoing messages come back from
//! `poll(now)`; the runtime (`gcs::net`) only moves bytes.
//!
//! Time: `now` is seconds on the ground station's own clock (from its start). The scenario
//! clock `t = now - start` begins at `t = -r` once [`GroundStation::begin`] is called, so that
//! the first follower setpoints, sent during `[-r, 0)`, land at `t = 0` just as the
//! simulation world's predictions in flight do.

use crate::commander::{CommandEvent, Commander};
use crate::config::Scenario;
use crate::external::{Gate, Intake, StandardTelemetry};
use crate::load::LoopLoad;
use crate::manager::FormationManager;
use crate::metrics::{Measure, Summary, Trace};
use crate::predictor::PredictorKind;
use crate::ring::Ring;
use crate::setpoint::StockEncoder;
use crate::streams::{StreamEvent, StreamRequests, Wanted};
use crate::vehicles::{
    Drops, GateLog, LinkState, Role, TelemetryLag, VehicleEntry, FUTURE_TELEMETRY, GATE_LOG_EVERY,
    REBOOT_SEEN_FOR, VEHICLE_LAG_LIMIT,
};
use nalgebra::{Vector2, Vector4};
use proto::autopilot::Autopilot;
use proto::contract::{
    telemetry_time_ms, timesync_request, timesync_rtt, Heartbeat, StockStatus, TelemetryAssembler,
    VehicleStatus, GCS_COMPONENT_ID, HEARTBEAT_RATE_HZ,
};
use proto::frame::RawFrame;
use proto::signing::Verifier;
use proto::MavMessage;
use std::collections::BTreeMap;

/// Timing and identity of the ground station.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StationConfig {
    /// Its own system id (default 255).
    pub system_id: u8,
    /// Setpoint period [s] (default 0.02, 50 Hz); the predictor runs at this step.
    pub setpoint_period: f64,
    /// Heartbeat and TIMESYNC period [s] (default 1).
    pub heartbeat_period: f64,
    /// A vehicle whose heartbeats stop for this long is marked lost [s] (default 3).
    pub lost_after: f64,
    /// Leader telemetry older than this is stale: followers then get no setpoints, so they
    /// coast and hold instead of chasing an old prediction [s] (default 0.5).
    pub leader_stale_after: f64,
    /// A stock follower whose firmware keeps refusing to arm for a reason that passes with
    /// time (pre-arm checks, EKF not ready) is tried this long before it is refused [s]
    /// (default [`crate::commander::ARM_TIMEOUT`], 120); the formation waits for it as long.
    pub arm_timeout: f64,
    /// What the ground station does about the stock followers' own failsafe for a lost
    /// ground station ([`crate::failsafe`]; default: enable ArduPilot's where it is off).
    pub failsafe: crate::failsafe::FailsafePolicy,
}

impl Default for StationConfig {
    fn default() -> Self {
        Self {
            system_id: 255,
            setpoint_period: 0.02,
            heartbeat_period: 1.0 / HEARTBEAT_RATE_HZ,
            lost_after: 3.0,
            leader_stale_after: 0.5,
            arm_timeout: crate::commander::ARM_TIMEOUT,
            failsafe: crate::failsafe::FailsafePolicy::default(),
        }
    }
}

/// Something the ground station wants logged, with the station time it happened.
#[derive(Debug, Clone, PartialEq)]
pub enum StationEvent {
    /// A vehicle was heard for the first time.
    Joined(u8),
    /// A vehicle's heartbeats stopped.
    Lost(u8),
    /// A lost vehicle is back.
    Returned(u8),
    /// A vehicle's clock went backwards: it restarted.
    Restarted(u8),
    /// A vehicle reported a new mode, arming or controller state.
    Mode(u8, VehicleStatus),
    /// The leader's telemetry went stale: followers get no setpoints until it is fresh again.
    LeaderStale,
    /// The leader's telemetry is fresh again.
    LeaderFresh,
    /// The command handshake with a vehicle moved on ([`crate::commander`]).
    Command(u8, CommandEvent),
    /// A stock vehicle reported a new mode or arming.
    StockMode(u8, StockStatus),
    /// A vehicle's standard telemetry began to be refused for this reason
    /// ([`crate::external`]; logged once per run of refusals and at most once a second, with
    /// the refusals not logged since the last line; every one is counted in its drops).
    Gated(u8, Gate, u64),
    /// A vehicle's standard telemetry (re)started a track: its first sample, or gated samples
    /// that agreed with each other for long enough (a restart, a reset of its position).
    Anchored(u8, Option<Gate>),
    /// A vehicle's stream requests moved on ([`crate::streams::StreamRequests`]).
    Streams(u8, StreamEvent),
    /// A stock follower's failsafe parameters were read, set, left off or not answered
    /// ([`crate::failsafe`]).
    Failsafe(u8, crate::failsafe::FailsafeEvent),
    /// A vehicle's STATUSTEXT: its severity and text (every one is logged).
    Text(u8, proto::dialect::MavSeverity, String),
    /// A vehicle on standard telemetry reported its pre-arm checks passing (`true`) or
    /// failing in SYS_STATUS.
    PreArm(u8, bool),
    /// A follower's formation error went past the bound the scenario implies (error, bound
    /// [m]): the run has diverged (logged once).
    Diverged(u8, f64, f64),
    /// A follower's heartbeat is another autopilot's (said, the scenario's): not taken.
    WrongAutopilot(u8, Autopilot, Autopilot),
    /// A vehicle's route moved (from, to) after its old address fell silent.
    RouteMoved(u8, String, String),
    /// A vehicle's mission moved on ([`crate::mission`]: the upload, AUTO, arming).
    Mission(u8, crate::mission::MissionEvent),
    /// A second source spoke for a vehicle whose route was live (live, other): its frames
    /// are dropped; for the leader, the followers are held while it lasts.
    RouteConflict(u8, String, String),
    /// Two vehicles came closer than `safety.min_separation` (their ids, the distance [m]):
    /// once per episode ([`crate::safety`]).
    SeparationWarning(u8, u8, f64),
    /// A warned pair is apart again: its episode is over.
    SeparationClear(u8, u8),
    /// Two vehicles came closer than `safety.hard_separation` (ids, distance [m]): both held.
    SeparationHold(u8, u8, f64),
    /// A held pair may go on (apart, or their targets lead them apart): released.
    SeparationRelease(u8, u8),
    /// A vehicle's target left the fence's allowed region and was clamped (from, to, x north
    /// and y east [m]); once per episode, every clamp counted.
    FenceClamp(u8, [f64; 2], [f64; 2]),
    /// A vehicle's targets are inside the allowed region again.
    FenceClear(u8),
    /// A vehicle is outside the fence's polygon (its position [m]): held.
    FenceOutside(u8, [f64; 2]),
    /// A vehicle held outside is in the allowed region again: released.
    FenceInside(u8),
    /// The operator did this ([`GroundStation::operate`]).
    Operator(OperatorAction),
}

/// What the operator can do to a running formation (the terminal's keys, the signals).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case", tag = "action", content = "sysid")]
pub enum OperatorAction {
    /// Hold every vehicle and pause the scenario's clock.
    HoldAll,
    /// Release every vehicle the operator holds and run the scenario's clock on from where it
    /// paused.
    ResumeAll,
    /// Hold one vehicle (the formation goes on without it).
    Hold(u8),
    /// Release one vehicle the operator held.
    Release(u8),
    /// Disarm every vehicle (held, and armed again by a resume).
    DisarmAll,
    /// End the run: every vehicle put in HOLD, the files written, as on SIGINT.
    Quit,
}

impl OperatorAction {
    /// Its words in the event log and the status.
    pub fn label(self) -> String {
        match self {
            OperatorAction::HoldAll => "hold all: every vehicle held, scenario clock paused".into(),
            OperatorAction::ResumeAll => {
                "resume: every vehicle released, scenario clock runs".into()
            }
            OperatorAction::Hold(id) => format!("hold sysid={id}"),
            OperatorAction::Release(id) => format!("release sysid={id}"),
            OperatorAction::DisarmAll => "disarm all: every vehicle held and disarmed".into(),
            OperatorAction::Quit => "quit: holding every vehicle, writing the files".into(),
        }
    }
}

/// A message to send and who it is for (0 = everyone).
#[derive(Debug, Clone, PartialEq)]
pub struct Outgoing {
    /// Target system id, 0 for broadcast.
    pub target_system: u8,
    /// The message.
    pub message: MavMessage,
}

/// Messages as (target system id, message), to send.
fn addressed(out: Vec<(u8, MavMessage)>) -> impl Iterator<Item = Outgoing> {
    out.into_iter().map(|(target_system, message)| Outgoing {
        target_system,
        message,
    })
}

/// The ground station core.
#[derive(Debug)]
pub struct GroundStation {
    pub(crate) cfg: StationConfig,
    /// With `link.delay = "measured"`: each follower's measured horizon ([`crate::delay`]).
    pub(crate) measured: Option<crate::delay::MeasuredHorizons>,
    pub(crate) scenario: Scenario,
    pub(crate) formation: FormationManager,
    pub(crate) leader_id: u8,
    pub(crate) follower_ids: Vec<u8>,
    pub(crate) vehicles: BTreeMap<u8, VehicleEntry>,
    pub(crate) assembler: TelemetryAssembler,
    /// Station time of scenario t = 0, once begun.
    pub(crate) start: Option<f64>,
    pub(crate) next_tick: Option<f64>,
    /// Before the scenario begins: station time of the next setpoint to the stock followers
    /// that take one already (a PX4 vehicle's Offboard pre-stream, one armed early).
    pub(crate) next_stage: f64,
    pub(crate) tick_index: u64,
    pub(crate) next_heartbeat: f64,
    pub(crate) leader_omega_sum: Vector2<f64>,
    pub(crate) leader_omega_count: u32,
    pub(crate) leader_omega_last: Vector2<f64>,
    /// Predictions in flight, one per tick, to measure the prediction error on arrival.
    pub(crate) predictions: Ring<Vector4<f64>>,
    pub(crate) measure: Measure,
    pub(crate) trace: Trace,
    pub(crate) events: Vec<(f64, StationEvent)>,
    /// Frames dropped that name no vehicle of the scenario.
    pub unattributed: Drops,
    pub(crate) verifier: Option<Verifier>,
    pub(crate) leader_fresh: bool,
    /// Until when a second source for the leader's id holds the followers [station clock].
    pub(crate) leader_contested_until: f64,
    /// The formation error past which the run has diverged ([`crate::metrics::divergence_bound`]).
    pub(crate) divergence_bound: Option<f64>,
    /// The first follower past it: (scenario time, system id, error).
    pub(crate) diverged: Option<String>,
    /// How late the ticks ran.
    pub(crate) load: LoopLoad,
    /// Arms the vehicles and puts them in FORMATION, and in HOLD on exit.
    pub(crate) commander: Commander,
    /// Stock followers' setpoint encoders by system id ([`crate::setpoint`]).
    pub(crate) stock: BTreeMap<u8, StockEncoder>,
    /// Vehicles that report standard telemetry (an external leader, stock followers), by
    /// system id, and the gate each is refusing samples for, if any.
    pub(crate) standard: BTreeMap<u8, (StandardTelemetry, GateLog)>,
    /// What those vehicles are asked to stream.
    pub(crate) streams: StreamRequests,
    /// The stock followers' failsafe parameters ([`crate::failsafe`]).
    pub(crate) failsafe: crate::failsafe::FailsafeChecks,
    /// Start of the stream rates' current window [s].
    pub(crate) streams_window: f64,
    /// The leader is an external vehicle: not commanded, no setpoint, its state from
    /// `standard`.
    pub(crate) external_leader: bool,
    /// The predictor starts again from the external leader's next state (a new track, or
    /// fresh after stale).
    pub(crate) restart_predictor: bool,
    /// Missions uploaded to vehicles ([`crate::mission`]): the external leader's, and the
    /// fence of each ArduPilot follower (which is armed only once its fence is settled).
    pub(crate) missions: crate::mission::Missions,
    /// Station time the operator paused the scenario's clock at (hold all), while paused.
    pub(crate) paused_at: Option<f64>,
    /// The operator's actions so far, with their station times.
    pub(crate) operator_log: Vec<(f64, OperatorAction)>,
    /// The separation between the vehicles at the last tick ([`crate::separation`]).
    pub(crate) separation: LiveSeparation,
    /// The separation and fence checks' state ([`crate::safety`]).
    pub(crate) safety: crate::safety::SafetyWatch,
}

/// The separation the ground station measured at its last tick.
#[derive(Debug, Clone, Default)]
pub(crate) struct LiveSeparation {
    /// The positions known, 0 the leader, i follower i (NaN: unknown).
    pub(crate) points: Vec<Vector2<f64>>,
    /// The closest pair: (vehicle a, vehicle b, distance [m]).
    pub(crate) closest: Option<(usize, usize, f64)>,
}

impl GroundStation {
    /// A ground station for `scenario` running predictor `kind`.
    pub fn new(scenario: &Scenario, kind: PredictorKind, cfg: StationConfig) -> Self {
        let formation = FormationManager::new(scenario, kind, cfg.setpoint_period);
        let mut vehicles = BTreeMap::new();
        vehicles.insert(scenario.leader.system_id, VehicleEntry::new(Role::Leader));
        for (i, f) in scenario.followers.iter().enumerate() {
            vehicles.insert(f.robot.system_id, VehicleEntry::new(Role::Follower(i)));
        }
        let n = (scenario.delay / cfg.setpoint_period).round() as usize;
        Self {
            measured: scenario
                .measured_delay
                .then(|| crate::delay::MeasuredHorizons::new(scenario, kind, cfg.setpoint_period)),
            cfg,
            formation,
            leader_id: scenario.leader.system_id,
            follower_ids: scenario
                .followers
                .iter()
                .map(|f| f.robot.system_id)
                .collect(),
            vehicles,
            assembler: TelemetryAssembler::new(),
            start: None,
            next_tick: None,
            next_stage: 0.0,
            tick_index: 0,
            next_heartbeat: 0.0,
            leader_omega_sum: Vector2::zeros(),
            leader_omega_count: 0,
            leader_omega_last: Vector2::zeros(),
            predictions: FormationManager::predictions_in_flight(n, scenario.leader_zeta0()),
            measure: Measure::new(scenario.metrics),
            trace: Trace::default(),
            events: Vec::new(),
            unattributed: Drops::default(),
            verifier: None,
            leader_fresh: true,
            leader_contested_until: f64::NEG_INFINITY,
            divergence_bound: crate::metrics::divergence_bound(scenario),
            diverged: None,
            load: LoopLoad::default(),
            commander: Commander::with_arm_timeout(
                cfg.arm_timeout,
                std::iter::once(&scenario.leader)
                    .filter(|_| scenario.external.is_none())
                    .map(|l| (l.system_id, 0.0, Autopilot::Formation))
                    .chain(
                        scenario
                            .followers
                            .iter()
                            .map(|f| (f.robot.system_id, scenario.delay, f.autopilot)),
                    ),
            ),
            stock: scenario
                .followers
                .iter()
                .filter(|f| f.autopilot != Autopilot::Formation)
                .map(|f| (f.robot.system_id, StockEncoder::with_px4_lead(f.px4_lead)))
                .collect(),
            standard: BTreeMap::new(),
            streams: StreamRequests::new(),
            failsafe: crate::failsafe::FailsafeChecks::new(cfg.failsafe),
            streams_window: 0.0,
            external_leader: scenario.external.is_some(),
            restart_predictor: false,
            missions: crate::mission::Missions::new(scenario, cfg.system_id, cfg.arm_timeout),
            paused_at: None,
            operator_log: Vec::new(),
            separation: LiveSeparation::default(),
            safety: Default::default(),
            scenario: scenario.clone(),
        }
        .with_standard_telemetry()
    }

    /// Sets up the standard-telemetry intake ([`crate::external`]) of the external leader and
    /// of every follower whose autopilot is not ours, and what each is asked to stream: its
    /// position message at the setpoint rate, ATTITUDE at 10 Hz.
    fn with_standard_telemetry(mut self) -> Self {
        use crate::schema::{PositionSource, ATTITUDE_ID};
        let sc = &self.scenario;
        let mut standard = Vec::new();
        if let Some(ext) = sc.external {
            standard.push((sc.leader.system_id, ext.position, 0.0));
        }
        for f in &sc.followers {
            if f.autopilot != proto::autopilot::Autopilot::Formation {
                standard.push((f.robot.system_id, PositionSource::Global, sc.delay));
                self.failsafe.add(f.robot.system_id, f.autopilot, sc.delay);
            }
        }
        for (id, source, delay) in standard {
            if let Some(v) = self.vehicles.get_mut(&id) {
                v.turning = true;
            }
            self.standard.insert(
                id,
                (StandardTelemetry::new(source, sc.home), GateLog::default()),
            );
            self.streams.add(
                id,
                delay,
                vec![
                    Wanted {
                        message_id: source.message_id(),
                        rate: 1.0 / self.cfg.setpoint_period,
                    },
                    Wanted {
                        message_id: ATTITUDE_ID,
                        rate: 10.0,
                    },
                ],
            );
        }
        self
    }

    /// Vehicles on standard telemetry: each one's gate counters.
    pub fn standard_telemetry(&self) -> impl Iterator<Item = (u8, &StandardTelemetry)> {
        self.standard.iter().map(|(id, (a, _))| (*id, a))
    }

    /// The stock followers' failsafe parameters ([`crate::failsafe`]).
    pub fn failsafe_checks(&self) -> &crate::failsafe::FailsafeChecks {
        &self.failsafe
    }

    /// What the vehicles on standard telemetry are asked to stream, and how it went.
    pub fn stream_requests(&self) -> &StreamRequests {
        &self.streams
    }

    /// How well it keeps up so far.
    pub fn load(&self) -> LoopLoad {
        self.load
    }

    /// Notes that `frames` received frames waited to be taken in at once.
    pub fn note_backlog(&mut self, frames: usize) {
        self.load.max_backlog = self.load.max_backlog.max(frames as u64);
    }

    /// True when the run was degraded by overload: the ground station's ticks ran late
    /// ([`LoopLoad::degraded`]) or a vehicle's telemetry fell more than
    /// [`VEHICLE_LAG_LIMIT`] behind its own clock.
    pub fn degraded(&self) -> bool {
        self.load.degraded() || self.max_vehicle_lag() > VEHICLE_LAG_LIMIT
    }

    /// Why the run diverged, if it did: the first follower whose formation error went past
    /// the bound the scenario implies, or the first of our vehicles that reported its
    /// controller ran away (its CRITICAL `Diverged (...)` STATUSTEXT).
    pub fn diverged(&self) -> Option<&str> {
        self.diverged.as_deref()
    }

    /// The largest lag any vehicle's telemetry showed so far [s].
    pub fn max_vehicle_lag(&self) -> f64 {
        self.vehicles
            .values()
            .map(|v| v.lag.max)
            .fold(0.0, f64::max)
    }

    /// The predictor in use.
    pub fn predictor(&self) -> PredictorKind {
        self.formation.predictor_kind()
    }

    /// The vehicles by system id.
    pub fn vehicles(&self) -> &BTreeMap<u8, VehicleEntry> {
        &self.vehicles
    }

    /// True when every vehicle of the scenario has sent a heartbeat and is not lost.
    pub fn all_up(&self) -> bool {
        self.vehicles.values().all(|v| v.state == LinkState::Up)
    }

    /// Starts the scenario clock: `t = -r` now, `t = 0` after the delay. Held by the operator
    /// (hold all) before, it starts paused.
    pub fn begin(&mut self, now: f64) {
        let start = now + self.formation.delay();
        self.start = Some(start);
        self.next_tick = Some(now);
        if self.paused_at.is_some() {
            self.paused_at = Some(now);
        }
    }

    /// The operator's `action` at `now`. Holding every vehicle pauses the scenario's clock
    /// (no formation tick runs, no setpoint goes out) and resuming runs it on from where it
    /// stopped, so the leader's path goes on from where the fleet stands; holding one vehicle
    /// leaves the clock and the others alone. Logged as an event; [`OperatorAction::Quit`] is
    /// only logged (the shell ends the run).
    pub fn operate(&mut self, now: f64, action: OperatorAction) {
        use crate::commander::HoldCause::Operator;
        self.operator_log.push((now, action));
        self.events.push((now, StationEvent::Operator(action)));
        let ids: Vec<u8> = self.commander.vehicles().keys().copied().collect();
        match action {
            OperatorAction::HoldAll | OperatorAction::DisarmAll => {
                for &id in &ids {
                    if action == OperatorAction::DisarmAll {
                        self.commander.disarm(now, id);
                    } else {
                        self.commander.hold(now, id, Operator);
                    }
                }
                if self.paused_at.is_none() {
                    self.paused_at = Some(now);
                }
            }
            OperatorAction::ResumeAll => {
                for &id in &ids {
                    self.commander.release(now, id, Operator);
                }
                if let Some(at) = self.paused_at.take() {
                    let paused = (now - at).max(0.0);
                    if let Some(start) = &mut self.start {
                        *start += paused;
                        self.next_tick = Some(
                            *start - self.formation.delay()
                                + self.tick_index as f64 * self.cfg.setpoint_period,
                        );
                    }
                }
            }
            OperatorAction::Hold(id) => {
                self.commander.hold(now, id, Operator);
            }
            OperatorAction::Release(id) => {
                self.commander.release(now, id, Operator);
            }
            OperatorAction::Quit => {}
        }
        self.take_command_events();
    }

    /// Holds vehicle `id` for `cause` at `now` ([`Commander::hold`]); false if that cause held
    /// it already.
    pub fn hold(&mut self, now: f64, id: u8, cause: crate::commander::HoldCause) -> bool {
        let changed = self.commander.hold(now, id, cause);
        self.take_command_events();
        changed
    }

    /// Releases `cause`'s hold of vehicle `id` at `now` ([`Commander::release`]); false if
    /// that cause did not hold it.
    pub fn release(&mut self, now: f64, id: u8, cause: crate::commander::HoldCause) -> bool {
        let changed = self.commander.release(now, id, cause);
        self.take_command_events();
        changed
    }

    /// True while the operator has paused the scenario's clock (hold all).
    pub fn paused(&self) -> bool {
        self.paused_at.is_some()
    }

    /// The operator's actions so far, with their station times.
    pub fn operator_log(&self) -> &[(f64, OperatorAction)] {
        &self.operator_log
    }

    /// True once [`GroundStation::begin`] was called.
    pub fn begun(&self) -> bool {
        self.start.is_some()
    }

    /// Station time of the next thing [`GroundStation::poll`] has to do: a heartbeat or a
    /// formation tick. Nothing changes before it unless a message arrives.
    pub fn next_deadline(&self) -> f64 {
        let stage = if self.start.is_none() && !self.stock.is_empty() {
            self.next_stage
        } else {
            f64::INFINITY
        };
        self.next_tick
            .filter(|_| self.paused_at.is_none())
            .map_or(self.next_heartbeat, |t| t.min(self.next_heartbeat))
            .min(self.commander.next_deadline())
            .min(self.streams.next_deadline())
            .min(self.failsafe.next_deadline())
            .min(self.missions.next_deadline())
            .min(stage)
    }

    /// True when the scenario may begin: every vehicle is up and no stock follower is still
    /// being armed (its firmware's checks may take a while after a cold boot; bounded by the
    /// arming timeout).
    pub fn ready_to_begin(&self) -> bool {
        self.all_up() && self.commander.stock_settled() && self.missions.settled()
    }

    /// True while a stock follower that was heard is still being put in its mode and armed.
    pub fn stock_arming(&self) -> bool {
        !self.commander.stock_settled() || !self.missions.settled()
    }

    /// Missions uploaded to vehicles ([`crate::mission`]).
    pub fn missions(&self) -> &crate::mission::Missions {
        &self.missions
    }

    /// The command handshake with every vehicle.
    pub fn commander(&self) -> &Commander {
        &self.commander
    }

    /// Ends the formation at `now` and puts every vehicle in HOLD: from now on
    /// [`GroundStation::poll_exit`] sends the HOLD commands, until [`GroundStation::exit_done`].
    pub fn begin_exit(&mut self, now: f64) {
        self.commander.begin_exit(now);
    }

    /// The exit's HOLD commands due at `now` (no heartbeat, no setpoint: the formation is
    /// over).
    pub fn poll_exit(&mut self, now: f64) -> Vec<Outgoing> {
        let out = self.commands(now);
        self.take_command_events();
        out
    }

    /// True once every vehicle answered the exit's HOLD or its wait is over.
    pub fn exit_done(&self, now: f64) -> bool {
        self.commander.exit_done(now)
    }

    /// The commander's commands due at `now`.
    fn commands(&mut self, now: f64) -> Vec<Outgoing> {
        addressed(self.commander.poll(now)).collect()
    }

    pub(crate) fn take_command_events(&mut self) {
        for (at, id, e) in self.commander.take_events() {
            self.events.push((at, StationEvent::Command(id, e)));
        }
        for (at, id, e) in self.missions.take_events() {
            self.events.push((at, StationEvent::Mission(id, e)));
        }
    }

    /// Scenario time at station time `now`, once begun.
    pub fn scenario_time(&self, now: f64) -> Option<f64> {
        let now = self.paused_at.map_or(now, |p| p.min(now));
        self.start.map(|s| now - s)
    }

    /// True once the scenario's duration has elapsed.
    pub fn finished(&self, now: f64) -> bool {
        self.scenario_time(now)
            .is_some_and(|t| t >= self.scenario.steps as f64 * self.scenario.dt)
    }

    /// Checks signatures from now on: only frames signed with the verifier's key get in.
    pub fn set_verifier(&mut self, verifier: Verifier) {
        self.verifier = Some(verifier);
    }

    /// Where a drop for `sysid` is counted.
    fn drops_for(&mut self, sysid: u8) -> &mut Drops {
        match self.vehicles.get_mut(&sysid) {
            Some(v) => &mut v.drops,
            None => &mut self.unattributed,
        }
    }

    /// Counts a frame dropped before it reached the core (e.g. by the shell's routing checks).
    pub fn count_wrong_sender(&mut self, sysid: u8) {
        self.drops_for(sysid).wrong_sender += 1;
    }

    /// Whether every frame the core takes in has had its signature checked: a signed frame is
    /// then enough to move a vehicle's route.
    pub fn verifying(&self) -> bool {
        self.verifier.is_some()
    }

    /// A frame claiming `sysid` came at `now` from `other` while its route `live` was live:
    /// counted and dropped by the shell, named in an event when `first`. While the leader's id
    /// is contested the followers get no setpoints: neither source is believed until one of
    /// them has been silent for [`proto::route::ROUTE_SILENCE`].
    pub fn note_route_conflict(
        &mut self,
        now: f64,
        sysid: u8,
        live: String,
        other: String,
        first: bool,
    ) {
        self.drops_for(sysid).route_conflict += 1;
        if sysid == self.leader_id && self.vehicles.contains_key(&sysid) {
            self.leader_contested_until = now + proto::route::ROUTE_SILENCE;
        }
        if first {
            self.events
                .push((now, StationEvent::RouteConflict(sysid, live, other)));
        }
    }

    /// A vehicle's route moved at `now` from `from` to `to` (its old address fell silent).
    pub fn note_route_moved(&mut self, now: f64, sysid: u8, from: String, to: String) {
        if let Some(v) = self.vehicles.get_mut(&sysid) {
            v.route_moves += 1;
        }
        self.events
            .push((now, StationEvent::RouteMoved(sysid, from, to)));
    }

    /// The whole receive path for one frame that arrived at `now` (station clock) and
    /// `unix_micros` (wall clock, for signature timestamps): signature check, decoding, then
    /// [`GroundStation::handle_message`]. Never panics, whatever the bytes.
    /// Returns true when the frame was authentic (or signing is off) and came from a vehicle
    /// of the scenario: only then may the shell route replies to where it came from.
    pub fn handle_frame(&mut self, now: f64, frame: &RawFrame, unix_micros: u64) -> bool {
        let sysid = frame.sysid();
        if let Some(m) = &mut self.measured {
            m.note_wall(now, unix_micros);
        }
        if let Some(v) = &mut self.verifier {
            if let Err(reason) = v.check(frame, unix_micros) {
                self.drops_for(sysid).signature.record(reason);
                return false;
            }
        }
        match frame.decode() {
            Ok(MavMessage::COMMAND_ACK(ack)) => {
                // The ACK names the sender it answers (its extension fields): another tool's
                // ACKs, which come on the same stream, are not ours. An autopilot that fills
                // no target (0, 0) answers whoever asked.
                let ours = (ack.target_system, ack.target_component)
                    == (self.cfg.system_id, GCS_COMPONENT_ID)
                    || (ack.target_system, ack.target_component) == (0, 0);
                self.handle_message(now, sysid, &MavMessage::COMMAND_ACK(ack.clone()));
                if ours && self.vehicles.contains_key(&sysid) {
                    self.commander.on_ack(now, sysid, ack.command, ack.result);
                    self.take_command_events();
                    self.missions.on_ack(now, sysid, ack.command, ack.result);
                    self.streams.on_ack(now, sysid, ack.command, ack.result);
                }
                self.vehicles.contains_key(&sysid)
            }
            Ok(msg) => {
                self.handle_message(now, sysid, &msg);
                self.vehicles.contains_key(&sysid)
            }
            Err(_) => {
                self.drops_for(sysid).undecodable += 1;
                false
            }
        }
    }

    /// Takes in a message from `sysid` that arrived at `now`.
    pub fn handle_message(&mut self, now: f64, sysid: u8, msg: &MavMessage) {
        let Some(entry) = self.vehicles.get_mut(&sysid) else {
            // Another ground station's traffic is not ours to count as an error.
            if !matches!(Heartbeat::decode(msg), Ok(Heartbeat::Gcs)) {
                self.unattributed.unknown_id += 1;
            }
            return;
        };
        entry.received += 1;
        entry.window_count += 1;
        if let Some(id) = crate::streams::stream_message_id(msg) {
            self.streams.on_message(now, sysid, id);
        }
        if let Some(m) = &mut self.measured {
            m.on_message(sysid, msg);
        }
        match msg {
            MavMessage::HEARTBEAT(_) => {
                match Heartbeat::decode(msg) {
                    Ok(Heartbeat::Vehicle(status)) => {
                        if entry.status != Some(status) {
                            self.events.push((now, StationEvent::Mode(sysid, status)));
                        }
                        entry.status = Some(status);
                        self.commander.on_heartbeat(now, sysid, status);
                    }
                    Ok(Heartbeat::Stock(status))
                        if self.follower_ids.contains(&sysid)
                            && follower_autopilot(&self.scenario, sysid) != status.autopilot =>
                    {
                        // A follower whose heartbeat is another autopilot's than its scenario
                        // says: its modes would be read in the wrong numbers. Not taken, said
                        // once.
                        let first = !std::mem::replace(&mut entry.wrong_autopilot, true);
                        if first {
                            self.events.push((
                                now,
                                StationEvent::WrongAutopilot(
                                    sysid,
                                    status.autopilot,
                                    follower_autopilot(&self.scenario, sysid),
                                ),
                            ));
                        }
                    }
                    Ok(Heartbeat::Stock(status)) => {
                        if entry.stock != Some(status) {
                            self.events
                                .push((now, StationEvent::StockMode(sysid, status)));
                        }
                        // A firmware that says it is booting again after it was up has
                        // restarted (a reboot): its heartbeat tells before its positions do
                        // (it has none until its GPS has a fix again).
                        let rebooted =
                            status.initialising() && entry.stock.is_some_and(|s| !s.initialising());
                        entry.stock = Some(status);
                        if rebooted {
                            entry.lag = TelemetryLag::default();
                            entry.rebooted_at = Some(now);
                            self.events.push((now, StationEvent::Restarted(sysid)));
                            self.commander.on_restart(now, sysid);
                            self.streams.start(now, sysid, true);
                            self.failsafe.start(now, sysid, true);
                        }
                        self.missions.on_heartbeat(now, sysid, status);
                        if !self.missions.holds_back(sysid) {
                            self.commander.on_heartbeat(now, sysid, status);
                        }
                    }
                    _ => {}
                }
                for (at, id, e) in self.commander.take_events() {
                    self.events.push((at, StationEvent::Command(id, e)));
                }
                match entry.state {
                    LinkState::Waiting => self.events.push((now, StationEvent::Joined(sysid))),
                    LinkState::Lost => {
                        entry.reconnects += 1;
                        self.events.push((now, StationEvent::Returned(sysid)));
                    }
                    LinkState::Up => {}
                }
                if entry.state != LinkState::Up {
                    // A vehicle heard for the first time (or again) gets the station's
                    // heartbeat and clock at the next poll, not up to a second later: the
                    // ones sent before it could be reached went nowhere.
                    self.next_heartbeat = self.next_heartbeat.min(now);
                }
                entry.state = LinkState::Up;
                entry.last_heartbeat = Some(now);
                self.streams.start(now, sysid, false);
                self.failsafe.start(now, sysid, false);
            }
            MavMessage::STATUSTEXT(d) => {
                if let Some(text) = entry.take_text(d) {
                    entry.last_text = Some((now, text.clone()));
                    // Our own vehicle's runaway failsafe (vehicle-sim's runtime) diverged the
                    // run, even though it held the vehicle well inside any bound.
                    let ours = follower_autopilot(&self.scenario, sysid) == Autopilot::Formation;
                    if ours
                        && self.diverged.is_none()
                        && d.severity == proto::dialect::MavSeverity::MAV_SEVERITY_CRITICAL
                        && text.starts_with("Diverged (")
                    {
                        self.diverged = Some(format!("sysid {sysid} said: {text}"));
                    }
                    self.commander.on_text(now, sysid, d.severity, &text);
                    self.events
                        .push((now, StationEvent::Text(sysid, d.severity, text)));
                    for (at, id, e) in self.commander.take_events() {
                        self.events.push((at, StationEvent::Command(id, e)));
                    }
                }
            }
            MavMessage::PARAM_VALUE(d) => {
                self.missions.on_message(now, sysid, msg);
                self.failsafe.on_value(now, sysid, d);
                for (at, id, e) in self.failsafe.take_events() {
                    self.events.push((at, StationEvent::Failsafe(id, e)));
                }
            }
            MavMessage::SYS_STATUS(d) => {
                use proto::dialect::MavSysStatusSensor as S;
                let bit = S::MAV_SYS_STATUS_PREARM_CHECK;
                if d.onboard_control_sensors_present.contains(bit) {
                    let ok = d.onboard_control_sensors_health.contains(bit);
                    if entry.prearm != Some(ok) && self.standard.contains_key(&sysid) {
                        self.events.push((now, StationEvent::PreArm(sysid, ok)));
                    }
                    entry.prearm = Some(ok);
                }
            }
            MavMessage::TIMESYNC(_) => {
                if let Some(rtt) = timesync_rtt(msg, nanos(now)) {
                    let rtt = rtt.as_secs_f64();
                    entry.rtt = Some(rtt);
                    entry.rtt_sum += rtt;
                    entry.rtt_count += 1;
                }
            }
            MavMessage::MISSION_REQUEST_INT(_) | MavMessage::MISSION_ACK(_) => {
                self.missions.on_message(now, sysid, msg);
            }
            #[allow(deprecated)]
            MavMessage::MISSION_REQUEST(_) => self.missions.on_message(now, sysid, msg),
            _ if self.standard.contains_key(&sysid) => self.standard_intake(now, sysid, msg),
            _ => {
                if let (Some(t_new), Some((rx, old))) = (telemetry_time_ms(msg), entry.telemetry) {
                    // The vehicle's clock cannot have run ahead of the station's since its
                    // last sample by more than the allowance.
                    let ahead =
                        (f64::from(t_new) - f64::from(old.time_boot_ms)) * 1e-3 - (now - rx);
                    if ahead > FUTURE_TELEMETRY {
                        entry.drops.future += 1;
                        return;
                    }
                    if t_new + 1000 < old.time_boot_ms {
                        // A clock that went back by more than a second means the vehicle
                        // restarted; its new samples must not be taken for stragglers.
                        self.assembler.forget(sysid);
                        entry.telemetry = None;
                        entry.lag = TelemetryLag::default();
                        self.events.push((now, StationEvent::Restarted(sysid)));
                        self.commander.on_restart(now, sysid);
                    } else if t_new < old.time_boot_ms {
                        entry.drops.stale += 1;
                    }
                }
                if let Some(tel) = self.assembler.push(sysid, msg) {
                    entry.lag.observe(now, tel.time_boot_ms);
                    entry.telemetry = Some((now, tel));
                    if sysid == self.leader_id {
                        self.leader_omega_sum += Vector2::new(tel.omega[0], tel.omega[1]);
                        self.leader_omega_count += 1;
                    }
                }
            }
        }
    }

    /// Standard telemetry from `sysid` (the external leader, a stock follower) that arrived
    /// at `now`: a sample taken becomes its telemetry, dated on the station's clock when it
    /// was taken, so the leader's state is extrapolated over its measured age
    /// ([`VehicleEntry::zeta_at`]); a gated one is counted in its drops and never reaches the
    /// predictor.
    fn standard_intake(&mut self, now: f64, sysid: u8, msg: &MavMessage) {
        let (Some((adapter, gating)), Some(entry)) =
            (self.standard.get_mut(&sysid), self.vehicles.get_mut(&sysid))
        else {
            return;
        };
        let sample = match adapter.push(now, msg) {
            Intake::Nothing => return,
            Intake::Sample(s) => s,
            Intake::Anchored(s, why) => {
                self.events.push((now, StationEvent::Anchored(sysid, why)));
                let seen = entry
                    .rebooted_at
                    .is_some_and(|at| now - at < REBOOT_SEEN_FOR);
                if why == Some(Gate::Backwards) && !seen {
                    // Its clock started again: a restart, as with our own vehicles (unless
                    // its heartbeat already said so).
                    entry.lag = TelemetryLag::default();
                    self.events.push((now, StationEvent::Restarted(sysid)));
                    self.commander.on_restart(now, sysid);
                    self.streams.start(now, sysid, true);
                    self.failsafe.start(now, sysid, true);
                }
                if sysid == self.leader_id {
                    self.restart_predictor = true;
                }
                s
            }
            Intake::Gated(gate) => {
                match gate {
                    Gate::Teleport => entry.drops.teleport += 1,
                    Gate::Repeat => entry.drops.repeat += 1,
                    Gate::Backwards => entry.drops.stale += 1,
                    Gate::Future => entry.drops.future += 1,
                    Gate::NoFix => entry.drops.no_fix += 1,
                }
                if gating.gate != Some(gate) {
                    gating.gate = Some(gate);
                    // At most a line a second per vehicle, whatever the refusals' pattern:
                    // the ones in between are counted on the next line (and all in drops).
                    if now - gating.logged_at >= GATE_LOG_EVERY {
                        gating.logged_at = now;
                        let unlogged = std::mem::take(&mut gating.unlogged);
                        self.events
                            .push((now, StationEvent::Gated(sysid, gate, unlogged)));
                        return;
                    }
                }
                gating.unlogged += 1;
                return;
            }
        };
        gating.gate = None;
        entry.lag.observe(now, sample.time_boot_ms);
        entry.telemetry = Some((sample.time, sample.telemetry()));
    }

    /// Events since the last call.
    pub fn take_events(&mut self) -> Vec<(f64, StationEvent)> {
        std::mem::take(&mut self.events)
    }

    /// Everything due at `now`: heartbeat and TIMESYNC once a period, and once the scenario
    /// has begun, one formation tick per setpoint period (several if the caller was late).
    pub fn poll(&mut self, now: f64) -> Vec<Outgoing> {
        let mut out = Vec::new();
        if now >= self.next_heartbeat {
            self.next_heartbeat = now + self.cfg.heartbeat_period;
            out.push(Outgoing {
                target_system: 0,
                message: Heartbeat::Gcs.encode(),
            });
            out.push(Outgoing {
                target_system: 0,
                message: timesync_request(nanos(now)),
            });
            self.update_link_states(now);
        }
        out.extend(self.commands(now));
        self.take_command_events();
        out.extend(addressed(self.streams.poll(now)));
        for (at, id, e) in self.streams.take_events() {
            self.events.push((at, StationEvent::Streams(id, e)));
        }
        out.extend(addressed(self.missions.poll(now)));
        out.extend(addressed(self.failsafe.poll(now)));
        for (at, id, e) in self.failsafe.take_events() {
            self.events.push((at, StationEvent::Failsafe(id, e)));
        }
        if self.start.is_none() && !self.stock.is_empty() && now >= self.next_stage {
            self.next_stage = now + self.cfg.setpoint_period;
            self.stage(now, &mut out);
        }
        let paused = self.paused_at.is_some();
        while let Some(tick) = self.next_tick.filter(|t| !paused && *t <= now) {
            self.load.tick(now - tick, self.cfg.setpoint_period);
            self.tick_index += 1;
            self.next_tick = Some(
                self.start.unwrap() - self.formation.delay()
                    + self.tick_index as f64 * self.cfg.setpoint_period,
            );
            self.tick(tick, &mut out);
        }
        out
    }

    fn update_link_states(&mut self, now: f64) {
        let span = now - self.streams_window;
        if span > 0.0 {
            self.streams.close_window(now, span);
        }
        self.streams_window = now;
        for (id, v) in &mut self.vehicles {
            let span = now - v.window_start;
            if span > 0.0 {
                v.rate = v.window_count as f64 / span;
            }
            v.window_count = 0;
            v.window_start = now;
            if v.state == LinkState::Up
                && v.last_heartbeat
                    .is_some_and(|h| now - h > self.cfg.lost_after)
            {
                v.state = LinkState::Lost;
                self.events.push((now, StationEvent::Lost(*id)));
            }
        }
    }

    /// The metrics so far, with what the safety checks did.
    pub fn summary(&self) -> Summary {
        Summary {
            safety: self.safety.counts,
            ..self.measure.summary()
        }
    }

    /// The closest pair of vehicles at the last tick, from the positions known: (system id,
    /// system id, distance [m]).
    pub fn separation_now(&self) -> Option<(u8, u8, f64)> {
        self.separation
            .closest
            .map(|(a, b, d)| (self.vehicle_id(a), self.vehicle_id(b), d))
    }

    /// The trace so far.
    pub fn trace(&self) -> &Trace {
        &self.trace
    }

    /// Latest formation error of follower `i` in the trace [m].
    pub fn latest_formation_error(&self, i: usize) -> Option<f64> {
        self.trace
            .rows
            .last()
            .map(|r| r.followers[i].formation_error)
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The formation logic: the latest leader prediction and the followers' offsets.
    pub fn formation(&self) -> &FormationManager {
        &self.formation
    }

    /// With `link.delay = "measured"`: the measured horizons.
    pub fn measured(&self) -> Option<&crate::delay::MeasuredHorizons> {
        self.measured.as_ref()
    }
}

/// The autopilot the follower with system id `id` runs (the leader and unknown ids: ours).
fn follower_autopilot(scenario: &Scenario, id: u8) -> Autopilot {
    scenario
        .followers
        .iter()
        .find(|f| f.robot.system_id == id)
        .map_or(Autopilot::Formation, |f| f.autopilot)
}

/// Station seconds as TIMESYNC nanoseconds.
fn nanos(now: f64) -> i64 {
    (now * 1e9).round() as i64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::external::VEHICLE_CLOCK_DRIFT;
    use crate::vehicles::extrapolate;
    use proptest::prelude::*;
    use proto::contract::VehicleTelemetry;
    use proto::contract::{VehicleMode, VehicleStatus};
    use proto::frame::{encode_v2, FrameParser};
    use proto::signing::{Signer, SigningKey};

    fn station() -> GroundStation {
        GroundStation::new(
            &Scenario::paper(),
            PredictorKind::Robust,
            StationConfig::default(),
        )
    }

    fn telemetry(ms: u32, x: f64) -> Vec<MavMessage> {
        VehicleTelemetry {
            time_boot_ms: ms,
            position: [x, 0.0],
            ..VehicleTelemetry::default()
        }
        .encode()
    }

    fn heartbeat() -> MavMessage {
        Heartbeat::Vehicle(VehicleStatus::formation(VehicleMode::Tracking)).encode()
    }

    #[test]
    fn tick_lateness_quantiles_to_half_a_millisecond() {
        let mut load = LoopLoad::default();
        // 1000 ticks late by 0.0, 0.1, ..., 99.9 ms.
        for k in 0..1000 {
            load.tick(f64::from(k) * 1e-4, 0.02);
        }
        // Rank 500 is 49.9 ms, in the bucket (49.5, 50] ms; rank 990 is 98.9 ms, in (98.5, 99].
        assert!((load.lateness_p50 - 0.050).abs() < 1e-12, "{load:?}");
        assert!((load.lateness_p99 - 0.099).abs() < 1e-12, "{load:?}");
        assert_eq!(load.late_ticks, 599, "ticks more than 40 ms late");
    }

    #[test]
    fn late_ticks_and_lagging_telemetry_make_a_run_degraded() {
        let mut g = station();
        for id in [1, 2, 3] {
            g.handle_message(0.0, id, &heartbeat());
        }
        g.begin(0.0);
        // On time for 2 s: 100 ticks.
        for k in 0..100 {
            g.poll(k as f64 * 0.02);
        }
        assert_eq!((g.load().ticks, g.load().late_ticks), (100, 0));
        assert!(!g.degraded());
        // Starved for 0.3 s: the 15 ticks due meanwhile run at once, 13 of them late.
        g.poll(2.3);
        let load = g.load();
        assert_eq!(load.ticks, 115);
        assert_eq!(load.late_ticks, 13, "ticks more than 40 ms late");
        assert!((load.max_lateness - 0.3).abs() < 1e-9, "{load:?}");
        // 100 ticks on time, then 15 late by 0.02, 0.04, ... 0.3 s: the median is on time;
        // the 99th percentile (rank 114 of 115) is 0.28 s, past the histogram's 250 ms, so
        // it is given as the largest lateness.
        assert_eq!(load.lateness_p50, 0.0, "{load:?}");
        assert_eq!(load.lateness_p99, load.max_lateness, "{load:?}");
        assert!(g.degraded(), "13 of 115 ticks late is more than 5 %");
        // Telemetry that falls behind the vehicle's own clock.
        let mut g = station();
        for k in 0..10u32 {
            for m in telemetry(k * 20, 0.0) {
                g.handle_message(f64::from(k) * 0.02, 2, &m);
            }
        }
        assert_eq!(g.vehicles()[&2].lag.max, 0.0);
        for m in telemetry(200, 0.0) {
            g.handle_message(0.2 + 0.6, 2, &m);
        }
        // 0.6 s late, less the drift allowed over the 0.02 s of vehicle clock since the last.
        let lag = g.vehicles()[&2].lag.max;
        assert!(
            (lag - (0.6 - VEHICLE_CLOCK_DRIFT * 0.02)).abs() < 1e-9,
            "{lag}"
        );
        assert!(g.degraded());
    }

    #[test]
    fn a_vehicle_clock_that_runs_slow_is_not_lag() {
        // A SITL clock 3 % slow: over 60 s its samples arrive 1.8 s later than its clock says
        // against the first one, with no lateness of their own (and a little jitter).
        let mut lag = TelemetryLag::default();
        for k in 0..3000u32 {
            let vehicle_ms = k * 20;
            let arrival = 5.0 + f64::from(vehicle_ms) * 1e-3 / 0.97 + 0.002 * f64::from(k % 3);
            lag.observe(arrival, vehicle_ms);
        }
        assert!(lag.max < 0.01, "{lag:?}");
        // A sample 0.6 s late is lag; the next ones, on time again, are not.
        lag.observe(5.0 + 60.0 / 0.97 + 0.6, 60_000);
        assert!(lag.now > 0.55 && lag.max > 0.55, "{lag:?}");
        for k in 1..=500u32 {
            let vehicle_ms = 60_000 + k * 20;
            lag.observe(5.0 + f64::from(vehicle_ms) * 1e-3 / 0.97, vehicle_ms);
        }
        assert!(lag.now < 0.01, "{lag:?}");
        // A clock that runs fast lowers the base at once: never a negative lag.
        let mut fast = TelemetryLag::default();
        for k in 0..1000u32 {
            let vehicle_ms = k * 20;
            fast.observe(f64::from(vehicle_ms) * 1e-3 / 1.03, vehicle_ms);
            assert!(fast.now >= 0.0 && fast.now < 1e-9, "{fast:?}");
        }
    }

    #[test]
    fn vehicles_join_get_lost_and_return() {
        let mut g = station();
        g.poll(0.0);
        for id in [1, 2, 3] {
            g.handle_message(0.1, id, &heartbeat());
        }
        assert!(g.all_up());
        g.handle_message(1.5, 1, &heartbeat());
        g.handle_message(1.5, 3, &heartbeat());
        for t in [1.0, 2.0, 3.0, 4.0] {
            g.poll(t);
        }
        assert_eq!(g.vehicles()[&2].state(), LinkState::Lost);
        g.handle_message(4.2, 2, &heartbeat());
        assert_eq!(g.vehicles()[&2].state(), LinkState::Up);
        assert_eq!(g.vehicles()[&2].reconnects, 1);
        let events: Vec<_> = g.take_events().into_iter().map(|(_, e)| e).collect();
        assert!(
            events.contains(&StationEvent::Lost(2)) && events.contains(&StationEvent::Returned(2))
        );
    }

    #[test]
    fn a_restarted_vehicle_is_taken_again_and_stale_samples_counted() {
        let mut g = station();
        for m in telemetry(5000, 1.0) {
            g.handle_message(5.0, 2, &m);
        }
        for m in telemetry(4980, 9.0) {
            g.handle_message(5.01, 2, &m);
        }
        assert_eq!(g.vehicles()[&2].drops.stale, 4);
        assert_eq!(g.vehicles()[&2].telemetry.unwrap().1.position[0], 1.0);
        // Its clock starts again from zero: a restart, not a straggler.
        for m in telemetry(20, 3.0) {
            g.handle_message(6.0, 2, &m);
        }
        assert_eq!(g.vehicles()[&2].telemetry.unwrap().1.position[0], 3.0);
        assert!(g
            .take_events()
            .iter()
            .any(|(_, e)| *e == StationEvent::Restarted(2)));
    }

    #[test]
    fn a_stock_follower_is_measured_from_its_standard_telemetry() {
        use proto::dialect::MavCmd;
        let mut sc = Scenario::paper();
        sc.followers[0].autopilot = proto::autopilot::Autopilot::ArdupilotRover;
        let mut g = GroundStation::new(&sc, PredictorKind::Robust, StationConfig::default());
        // Our contract's four messages are not what it reports: not taken from it.
        for m in telemetry(100, 5.0) {
            g.handle_message(0.1, 2, &m);
        }
        assert!(g.vehicles()[&2].telemetry.is_none());
        let k = proto::rover::Kinematics {
            time_boot_ms: 100,
            position: [-0.5, 0.5],
            velocity: [0.2, 0.0],
            heading: 0.0,
        };
        g.handle_message(0.15, 2, &proto::rover::global_position_int(&sc.home, &k));
        let (at, tel) = g.vehicles()[&2].telemetry.unwrap();
        assert_eq!(at, 0.15, "its first sample sets the clock offset: no age");
        assert!((tel.position[0] + 0.5).abs() < 0.02 && (tel.position[1] - 0.5).abs() < 0.02);
        assert_eq!(tel.velocity, [0.2, 0.0]);
        // Follower 3 is ours: by the contract, as ever.
        for m in telemetry(100, 1.0) {
            g.handle_message(0.1, 3, &m);
        }
        assert_eq!(g.vehicles()[&3].telemetry.unwrap().1.position, [1.0, 0.0]);
        // Only the stock follower is asked for streams, once heard.
        for id in [1, 2, 3] {
            g.handle_message(0.2, id, &heartbeat());
        }
        let asked = |out: &[Outgoing], id: u8| {
            out.iter().any(|o| {
                o.target_system == id
                    && matches!(&o.message, MavMessage::COMMAND_LONG(c)
                        if c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL)
            })
        };
        let out = g.poll(0.2);
        assert!(asked(&out, 2) && !asked(&out, 3) && !asked(&out, 1));
        // Its formation error is measured; its target and input, which it does not report,
        // are not invented.
        g.begin(0.2);
        let later = proto::rover::Kinematics {
            time_boot_ms: 560,
            position: [-0.408, 0.5],
            ..k
        };
        g.handle_message(
            0.61,
            2,
            &proto::rover::global_position_int(&sc.home, &later),
        );
        g.poll(0.61);
        let row = g.trace().rows.last().expect("a sample at t >= 0").clone();
        let f = &row.followers[0];
        assert!(f.formation_error.is_finite());
        assert_eq!(f.target, f.zeta);
    }

    #[test]
    fn standard_samples_are_extrapolated_along_their_turn() {
        // On the circle p = (R sin wt, R (1 - cos wt)) the extrapolation is exact.
        let (r, w) = (1.0, 0.2);
        let at = |t: f64| {
            let (s, c) = (w * t).sin_cos();
            ([r * s, r * (1.0 - c)], [r * w * c, r * w * s])
        };
        let (position, velocity) = at(3.0);
        let tel = VehicleTelemetry {
            position,
            velocity,
            turn_rate: w,
            ..VehicleTelemetry::default()
        };
        let (p, v) = at(3.15);
        let z = extrapolate(&tel, 0.15);
        let want = Vector4::new(p[0], p[1], v[0], v[1]);
        assert!((z - want).norm() < 1e-12, "{z} vs {want}");
        // Not turning: a straight line.
        let straight = VehicleTelemetry {
            turn_rate: 0.0,
            ..tel
        };
        let z = extrapolate(&straight, 0.15);
        let want = Vector4::new(
            position[0] + 0.15 * velocity[0],
            position[1] + 0.15 * velocity[1],
            velocity[0],
            velocity[1],
        );
        assert!((z - want).norm() < 1e-15);
    }

    #[test]
    fn no_follower_setpoints_while_the_leader_is_stale() {
        let mut g = station();
        for id in [1, 2, 3] {
            g.handle_message(0.0, id, &heartbeat());
        }
        g.begin(0.0);
        let count = |outs: &[Outgoing]| {
            outs.iter()
                .filter(|o| {
                    matches!(o.message, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_))
                        && o.target_system != 1
                })
                .count()
        };
        for m in telemetry(100, 0.0) {
            g.handle_message(1.0, 1, &m);
        }
        assert!(
            count(&g.poll(1.0)) > 0,
            "fresh leader: followers get setpoints"
        );
        assert!(count(&g.poll(1.5)) > 0, "0.5 s old is still fresh");
        assert_eq!(
            count(&g.poll(1.6)),
            0,
            "leader silent for more than 0.5 s: followers get none"
        );
        assert!(g
            .take_events()
            .iter()
            .any(|(_, e)| *e == StationEvent::LeaderStale));
    }

    #[test]
    fn with_signing_only_signed_frames_count_and_rejects_are_counted_by_reason() {
        let key = SigningKey::from_passphrase("k");
        let mut g = station();
        g.set_verifier(Verifier::new(key.clone(), false));
        let mut signer = Signer::new(key, 0);
        let now = 1_800_000_000_000_000;
        let good = RawFrame::parse(&signer.encode_signed(&heartbeat(), 2, 1, 0, now)).unwrap();
        assert!(g.handle_frame(0.0, &good, now));
        assert!(!g.handle_frame(0.0, &good, now), "replay");
        let unsigned = RawFrame::parse(&encode_v2(&heartbeat(), 2, 1, 1)).unwrap();
        assert!(!g.handle_frame(0.0, &unsigned, now));
        let d = g.vehicles()[&2].drops;
        assert_eq!(
            (d.signature.replay, d.signature.unsigned, d.total()),
            (1, 1, 2)
        );
        assert_eq!(g.vehicles()[&2].received, 1);
    }

    proptest! {
        #[test]
        fn arbitrary_bytes_never_panic_the_receive_path(
            chunks in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..300), 0..8),
            signing in any::<bool>(),
        ) {
            let mut g = station();
            if signing {
                g.set_verifier(Verifier::new(SigningKey::from_passphrase("k"), false));
            }
            g.begin(0.0);
            let mut parser = FrameParser::new();
            let mut now = 0.0;
            for c in &chunks {
                parser.push(c);
                while let Some(f) = parser.next_frame() {
                    now += 0.005;
                    g.handle_frame(now, &f, 1_800_000_000_000_000);
                }
                g.poll(now);
            }
        }
    }
}
