//! One vehicle as it appears on the wire: the [`VehicleRuntime`] (plant, controller, setpoint
//! handling), its receive filter ([`VehicleInbox`]), its framer (one sequence counter and one
//! signing stream for everything it sends) and its heartbeat schedule. Pure: frames come in as
//! bytes already parsed, with the vehicle's local time and the wall-clock time passed in; the
//! frames to send come back as bytes. The `vehicle-sim` process and the ground station's
//! network world (`gcs::netsim`) drive the same node, so both run one vehicle code path.
//!
//! A setpoint is applied at its time of validity ([`crate::validity`]): an early one waits,
//! one dated too far ahead is refused. With signing, the ground station's signed SYSTEM_TIME
//! puts its clock on the vehicle's, and a clock that went back there is a ground station that
//! started again.
//!
//! Commands (COMMAND_LONG, COMMAND_INT, SET_MODE) and parameter messages from the ground
//! station or an operator are carried out here ([`crate::commands`], [`crate::params`]), each
//! command answered by one COMMAND_ACK to its sender. A vehicle boots disarmed in HOLD unless
//! [`NodeConfig::autostart`]; its heartbeat reports the real [`VehicleStatus`], at once when it
//! changes.
//!
//! Time: `now` is seconds on the vehicle's own clock (0 at its start), the clock of
//! `time_boot_ms` and of its TIMESYNC answers; `unix_micros` only stamps signatures.

use crate::commands::{self, CommandCounters};
use crate::controller::ControllerKind;
use crate::inbox::{Command, CommandRequest, DropCounters, ParamRequest, VehicleInbox};
use crate::params::Params;
use crate::runtime::{RuntimeConfig, SetpointOutcome, VehicleRuntime};
use crate::stock::{FaultOn, Faults, StockProfile, StockTarget};
use crate::streams::{Published, Streams};
use crate::validity::{Due, ValidityClock};
use crate::vehicle::{Vehicle, VehicleConfig};
use proto::autopilot::Autopilot;
use proto::contract::{
    timesync_reply, FlightMode, Heartbeat, VehicleMode, VehicleStatus, GCS_SYSTEM_ID,
    HEARTBEAT_RATE_HZ, VEHICLE_COMPONENT_ID,
};
use proto::contract::{StationClock, TargetSetpoint};
use proto::dialect::{MavCmd, MavMessage, MavResult, MavSeverity, COMMAND_ACK_DATA};
use proto::frame::RawFrame;
use proto::rover::{self, Estimator, Home, Kinematics};
use proto::signing::{Framer, Signer, SigningKey, Verifier};

/// Who a vehicle is and whom it obeys.
#[derive(Debug, Clone)]
pub struct NodeConfig {
    /// Its MAVLink system id.
    pub system_id: u8,
    /// The only system id whose setpoints it obeys (the ground station's, default 255).
    pub gcs_system_id: u8,
    /// Signing key: when given, everything sent is signed and only correctly signed frames
    /// are obeyed.
    pub signing_key: Option<SigningKey>,
    /// Signing link id of its outgoing frames.
    pub link_id: u8,
    /// Timing of the runtime.
    pub runtime: RuntimeConfig,
    /// With signing: how far the ground station's wall clock may be from this vehicle's [s].
    /// Signed frames stamped earlier than the vehicle's start less this are refused as too
    /// old, so a restarted vehicle cannot be driven by frames recorded before it started; and
    /// the ground station's signed clock (SYSTEM_TIME) dates setpoints while it agrees with
    /// their arrivals within this (default 1).
    pub clock_skew: f64,
    /// Boot armed in FORMATION (following the ground station's setpoints at once, as the
    /// paper's vehicles do) instead of disarmed in HOLD, waiting to be armed (default false).
    pub autostart: bool,
    /// System ids besides the ground station's whose commands and parameter messages are
    /// obeyed (MAVProxy, QGroundControl, a MAVSDK program); setpoints stay the ground
    /// station's alone.
    pub operators: Vec<u8>,
    /// Where its local origin is on Earth, for GLOBAL_POSITION_INT and HOME_POSITION (default
    /// [`Home::SITL`]).
    pub home: Home,
    /// Which autopilot it behaves as (default ours, `formation`; `ardupilot-rover` and `px4`
    /// are the stock profiles of [`crate::stock`], which drive with their firmware's law,
    /// `stock-rover` and `px4-rover`).
    pub autopilot: Autopilot,
    /// Fault flags for tests (`--refuse`, `--ack-only`, `--takeover`).
    pub faults: Faults,
    /// A stock profile: its firmware's arming checks pass this long after boot [s] (None:
    /// as that firmware was measured, [`crate::stock::StockBoot`]; 0: at once).
    pub armable_after: Option<f64>,
}

/// Default of [`NodeConfig::clock_skew`] [s].
pub const DEFAULT_CLOCK_SKEW: f64 = 1.0;

impl Default for NodeConfig {
    /// What `vehicle-sim` runs with no flags: system id 1, obeying ground station 255, no
    /// signing, booting disarmed in HOLD at ArduPilot SITL's home.
    fn default() -> Self {
        Self {
            system_id: 1,
            gcs_system_id: GCS_SYSTEM_ID,
            signing_key: None,
            link_id: 0,
            runtime: RuntimeConfig::default(),
            clock_skew: DEFAULT_CLOCK_SKEW,
            autostart: false,
            operators: Vec::new(),
            home: Home::SITL,
            autopilot: Autopilot::Formation,
            faults: Faults::default(),
            armable_after: None,
        }
    }
}

/// How far ahead of its arrival a setpoint may be due before it is refused as `future` [s].
pub const MAX_EARLY: f64 = 2.0;

/// Stale setpoints in a row, each newer than the one before, that show a ground station
/// whose clock started again: half a second of 50 Hz setpoints.
pub const RESTART_RUN: usize = 25;

/// A setpoint due within this of its arrival is taken at once: it is on time, give or take
/// the scheduling of one control step [s].
pub const ON_TIME: f64 = 0.001;

/// Early setpoints waiting to be due, at most; beyond, the one due last is dropped (counted
/// `future`).
pub const MAX_WAITING: usize = 256;

/// What one received frame did.
#[derive(Debug, Default)]
pub struct Received {
    /// True when the frame was authentic and from the ground station: only then may the
    /// caller answer where it came from, so a forged frame cannot redirect telemetry.
    pub authentic: bool,
    /// The operator's system id when the frame was authentic and from an operator: the
    /// caller may answer there too.
    pub operator: Option<u8>,
    /// Frames to send back at once (a TIMESYNC answer, a COMMAND_ACK, a PARAM_VALUE).
    pub replies: Vec<Vec<u8>>,
}

/// The vehicle's wire-level core.
#[derive(Debug)]
pub struct VehicleNode {
    system_id: u8,
    runtime: VehicleRuntime,
    inbox: VehicleInbox,
    framer: Framer,
    next_heartbeat: f64,
    gcs_system_id: u8,
    reported: VehicleStatus,
    /// Commands answered, by result.
    commands: CommandCounters,
    /// The parameter protocol.
    params: Params,
    /// The ground station's clock, to apply each setpoint at its time of validity.
    validity: ValidityClock,
    /// Early setpoints and when they are due (local time), in arrival order.
    waiting: Vec<(f64, TargetSetpoint)>,
    /// Setpoints that arrived early and waited.
    early: u64,
    /// Stale setpoints in a row, each newer than the one before, and the last one's time of
    /// validity: a ground station whose clock started again.
    stale_run: (usize, u32),
    /// Times the ground station's clock was seen to start again.
    gcs_restarts: u64,
    /// The ground station's clock in its last signed SYSTEM_TIME [ms].
    station_clock: Option<StationClock>,
    /// How far apart two wall clocks may be [µs] (`NodeConfig::clock_skew`).
    clock_skew_micros: i64,
    /// What it publishes when.
    streams: Streams,
    /// Its local origin on Earth.
    home: Home,
    /// A stock autopilot profile, when it behaves as one.
    stock: Option<StockProfile>,
    /// The fault flags.
    faults: Faults,
    /// How far the takeover went: 0 not yet, 1 taken, 2 handed back.
    takeover_stage: u8,
    /// A stock profile's mode and arming last reported in its heartbeat.
    stock_reported: (u32, bool),
    /// Where it booted (its reported position then): PX4's home, where RTL drives to.
    boot_point: [f64; 2],
}

impl VehicleNode {
    /// A vehicle at its initial state, holding there until a setpoint arrives, started at
    /// wall-clock time `boot_unix_micros`.
    pub fn new(vehicle: &VehicleConfig, cfg: &NodeConfig, boot_unix_micros: u64) -> Self {
        let signer = cfg.signing_key.clone().map(|k| Signer::new(k, cfg.link_id));
        // A frame may come up to MAX_EARLY before its time, so the genuine ones it overtook
        // (a link's reordering, or an attacker's early copy) may be that far behind it.
        let verifier = cfg.signing_key.clone().map(|k| {
            Verifier::new(k, false)
                .with_replay_window(std::time::Duration::from_secs_f64(MAX_EARLY))
        });
        // Autostart: a vehicle already up (its boot is not waited for).
        let armable = cfg.autostart.then_some(0.0).or(cfg.armable_after);
        let mut stock = StockProfile::with_boot(
            cfg.autopilot,
            cfg.runtime.step,
            crate::stock::StockBoot::armable_after(cfg.autopilot, armable),
        );
        if let Some(st) = &mut stock {
            st.seed(u64::from(cfg.system_id));
        }
        let mut vehicle = vehicle.clone();
        if stock.is_some() {
            // A stock firmware drives with its own law.
            vehicle.controller = match cfg.autopilot {
                Autopilot::Px4 => ControllerKind::Px4Rover,
                _ => ControllerKind::StockRover,
            };
        }
        let mut runtime = VehicleRuntime::new(&vehicle, cfg.runtime);
        if cfg.autopilot == Autopilot::Px4 {
            // PX4's Ackermann rover law on the SIH rover (airframe 10045), the firmware it
            // imitates.
            let controller = runtime.vehicle_mut().controller_mut();
            let nominal = controller.feedback.params;
            controller.px4_ackermann = Some(crate::px4_ackermann::Px4AckermannLaw::new(nominal));
        }
        if cfg.autopilot == Autopilot::ArdupilotRover {
            // With the parameters of the SITL rover whose firmware it imitates.
            let law = &mut runtime.vehicle_mut().controller_mut().stock;
            let pos_p = law.params.pos_p;
            law.params = crate::stock_law::StockRoverParams::sitl_skid();
            law.params.pos_p = pos_p;
        }
        if !cfg.autostart {
            runtime.set_armed(false);
            runtime.set_flight_mode(FlightMode::Hold);
        } else if let Some(st) = &mut stock {
            let follow = st.follow_mode();
            st.force_mode(follow);
        }
        let boot_point = runtime.vehicle().state().position().into();
        let mut inbox = VehicleInbox::new(cfg.system_id, cfg.gcs_system_id, verifier)
            .with_operators(&cfg.operators);
        inbox.stock = stock.is_some();
        let skew = (cfg.clock_skew.max(0.0) * 1e6).min(u64::MAX as f64) as u64;
        inbox.refuse_before(boot_unix_micros.saturating_sub(skew));
        Self {
            system_id: cfg.system_id,
            gcs_system_id: cfg.gcs_system_id,
            reported: runtime.status(),
            commands: CommandCounters::default(),
            params: Params::new(),
            runtime,
            inbox,
            framer: Framer::new(cfg.system_id, VEHICLE_COMPONENT_ID, signer),
            next_heartbeat: 0.0,
            validity: ValidityClock::new(MAX_EARLY, cfg.clock_skew.max(0.0)),
            station_clock: None,
            clock_skew_micros: (cfg.clock_skew.max(0.0) * 1e6).min(i64::MAX as f64) as i64,
            waiting: Vec::new(),
            early: 0,
            stale_run: (0, 0),
            gcs_restarts: 0,
            streams: Streams::new(cfg.runtime.step, cfg.runtime.telemetry_period),
            home: cfg.home,
            stock_reported: stock
                .as_ref()
                .map_or((0, false), |s| (s.custom_mode(), !cfg.autostart)),
            boot_point,
            stock,
            faults: cfg.faults.clone(),
            takeover_stage: 0,
        }
    }

    /// Which autopilot it behaves as.
    pub fn autopilot(&self) -> Autopilot {
        self.stock
            .as_ref()
            .map_or(Autopilot::Formation, |s| s.autopilot())
    }

    /// Its stock profile, when it behaves as a stock autopilot.
    pub fn stock(&self) -> Option<&StockProfile> {
        self.stock.as_ref()
    }

    /// After a stock profile's mode changed: the runtime follows in GUIDED / OFFBOARD and
    /// holds otherwise; a new mode starts without a target.
    fn apply_stock_mode(&mut self) {
        let Some(st) = &self.stock else { return };
        let (following, returning) = (st.following(), st.returning());
        let mode = if following || returning {
            FlightMode::Formation
        } else {
            FlightMode::Hold
        };
        self.runtime.set_flight_mode(mode);
        self.runtime.clear_stock_target();
        // PX4's Auto modes (Hold, Return) leave their acceptance radius to Offboard.
        self.runtime.controller_mut().set_px4_auto(!following);
        if returning {
            // RTL: to where it booted, the target held there.
            let home = StockTarget::at(self.boot_point);
            self.runtime.on_stock_target(self.runtime.time(), home);
        }
    }

    /// The pilot of `--takeover`: MANUAL (our own profile: HOLD) at its time, back to GUIDED /
    /// OFFBOARD (FORMATION) at its second.
    fn poll_takeover(&mut self, t: f64) {
        let Some(tk) = self.faults.takeover else {
            return;
        };
        let take = self.takeover_stage == 0 && t >= tk.at;
        let back = self.takeover_stage == 1 && tk.back.is_some_and(|b| t >= b);
        if !(take || back) {
            return;
        }
        self.takeover_stage += 1;
        match &mut self.stock {
            Some(st) => {
                let mode = if take {
                    st.manual_mode()
                } else {
                    st.follow_mode()
                };
                st.force_mode(mode);
                self.apply_stock_mode();
            }
            None => self.runtime.set_flight_mode(if take {
                FlightMode::Hold
            } else {
                FlightMode::Formation
            }),
        }
    }

    /// The fault flags' answer to a command, when one applies.
    fn faulted(&self, command: Option<MavCmd>) -> Option<MavResult> {
        let on = match command? {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => FaultOn::Arm,
            MavCmd::MAV_CMD_DO_SET_MODE => FaultOn::Mode,
            _ => return None,
        };
        if self.faults.refuse.contains(&on) {
            Some(MavResult::MAV_RESULT_DENIED)
        } else if self.faults.ack_only.contains(&on) {
            Some(MavResult::MAV_RESULT_ACCEPTED)
        } else {
            None
        }
    }

    /// Its published streams.
    pub fn streams(&self) -> &Streams {
        &self.streams
    }

    /// Local time of its next step [s].
    pub fn time(&self) -> f64 {
        self.runtime.time()
    }

    /// Its current mode.
    pub fn mode(&self) -> VehicleMode {
        self.runtime.mode()
    }

    /// What its heartbeat reports: commanded mode, arming, controller state.
    pub fn status(&self) -> VehicleStatus {
        self.runtime.status()
    }

    /// Commands answered so far, by result.
    pub fn commands(&self) -> CommandCounters {
        self.commands
    }

    /// What the parameter protocol did so far.
    pub fn params(&self) -> crate::params::ParamCounters {
        self.params.counters
    }

    /// The runtime (controller, timing), to read what the parameters set.
    pub fn runtime(&self) -> &VehicleRuntime {
        &self.runtime
    }

    /// The robot.
    pub fn vehicle(&self) -> &Vehicle {
        self.runtime.vehicle()
    }

    /// Frames dropped on receipt so far, by reason (stale setpoints included).
    pub fn drops(&self) -> DropCounters {
        self.inbox.drops
    }

    /// Setpoints that passed the receive filter.
    pub fn setpoints(&self) -> u64 {
        self.inbox.setpoints
    }

    /// Setpoints that arrived before they were due and waited.
    pub fn early(&self) -> u64 {
        self.early
    }

    /// Takes one frame received at local time `now`: a setpoint becomes the target from the
    /// next step on, a TIMESYNC request is answered at once, everything not authentic from
    /// the ground station is dropped and counted.
    pub fn on_frame(&mut self, now: f64, frame: &RawFrame, unix_micros: u64) -> Received {
        let Some(command) = self.inbox.accept(frame, unix_micros) else {
            return Received::default();
        };
        let mut replies = Vec::new();
        let operator = (frame.sysid() != self.gcs_system_id).then_some(frame.sysid());
        if frame.msgid() == 0 && operator.is_none() {
            if let Some(st) = &mut self.stock {
                st.gcs_heartbeat(now);
            }
        }
        match command {
            Command::Setpoint(sp) => match self.validity.due(now, sp.time_of_validity_ms) {
                Due::Future => self.inbox.drops.future += 1,
                Due::At(due) if due <= now + ON_TIME => self.apply(now, sp),
                Due::At(due) => {
                    self.early += 1;
                    if self.waiting.len() == MAX_WAITING {
                        self.inbox.drops.future += 1;
                    } else {
                        self.waiting.push((due, sp));
                    }
                }
            },
            Command::Timesync(msg) => {
                // One nanosecond past the boot instant, so an answer is never mistaken for a
                // request (tc1 = 0).
                let now_ns = (now * 1e9).round() as i64 + 1;
                if let Some(reply) = timesync_reply(&msg, now_ns) {
                    replies.push(self.framer.frame(&reply, unix_micros));
                }
            }
            Command::StationClock { clock, signed } => {
                // Only the ground station's signed word is trusted: unsigned, anyone could
                // move every setpoint's due time with one datagram.
                if signed {
                    self.on_station_clock(now, clock, unix_micros);
                }
            }
            Command::Command(request) => {
                let (ack, follow) = self.command(request, unix_micros);
                replies.push(ack);
                replies.extend(follow.iter().map(|m| self.framer.frame(m, unix_micros)));
            }
            Command::SetMode { .. }
                if self.faulted(Some(MavCmd::MAV_CMD_DO_SET_MODE)).is_some() => {}
            Command::SetMode {
                base_mode,
                custom_mode,
            } => match &mut self.stock {
                Some(st) => {
                    // SET_MODE carries PX4's main and sub mode packed, ArduPilot's number.
                    let (main, sub) = match st.autopilot() {
                        Autopilot::Px4 => {
                            let (m, s) = proto::autopilot::px4::split(custom_mode);
                            (f32::from(m), f32::from(s))
                        }
                        _ => (custom_mode as f32, 0.0),
                    };
                    let params = [f32::from(base_mode), main, sub, 0.0, 0.0, 0.0, 0.0];
                    if st.set_mode(params, now) == MavResult::MAV_RESULT_ACCEPTED {
                        self.commands.set_mode += 1;
                        self.apply_stock_mode();
                    } else {
                        self.commands.set_mode_refused += 1;
                    }
                }
                None => commands::set_mode(
                    &mut self.runtime,
                    base_mode,
                    custom_mode,
                    &mut self.commands,
                ),
            },
            Command::StockTarget(msg) => {
                let z = self.runtime.vehicle().zeta();
                let heading = self.runtime.vehicle().state().th;
                if let Some(st) = &mut self.stock {
                    if let Some(t) = st.take_target(&msg, now, [z[0], z[1]], heading, &self.home) {
                        self.runtime.on_stock_target(now, t);
                    }
                }
            }
            Command::Mission(from, msg) => {
                if let Some(st) = &mut self.stock {
                    if st.autopilot() == Autopilot::ArdupilotRover {
                        st.fence.on_message(now, from, &msg, &self.home);
                        let out = st.fence.take_out();
                        replies.extend(out.iter().map(|m| self.framer.frame(m, unix_micros)));
                    }
                }
            }
            Command::DataStream {
                stream,
                rate_hz,
                start,
            } => {
                if let Some(st) = &mut self.stock {
                    st.request_data_stream(stream, rate_hz, start);
                }
            }
            Command::Param(from, request) => {
                // A stock profile's failsafe parameters first; every other name is ours.
                let stock = match (&mut self.stock, &request) {
                    (Some(st), ParamRequest::Read { name, .. }) => st.param(name, None),
                    (Some(st), ParamRequest::Set { name, value, .. }) => {
                        st.param(name, Some(*value))
                    }
                    _ => None,
                };
                let msgs = match stock {
                    Some(m) => vec![m],
                    None => self
                        .params
                        .handle(&mut self.runtime, &mut self.streams, from, request),
                };
                replies.extend(msgs.iter().map(|m| self.framer.frame(m, unix_micros)));
            }
            Command::Nothing => {}
        }
        Received {
            authentic: operator.is_none(),
            operator,
            replies,
        }
    }

    /// The ground station's signed clock, received at local time `now` and wall-clock
    /// `unix_micros`: the offset between its clock and this vehicle's, through the wall clock.
    /// A clock that went back, on a station that booted later (by more than the clock skew),
    /// is a ground station that started again: what was learnt of the old one is forgotten, so
    /// its first setpoints are taken at once. An older word of the same station (reordered,
    /// or a genuine copy held back and resent) changes nothing.
    fn on_station_clock(&mut self, now: f64, clock: StationClock, unix_micros: u64) {
        if let Some(last) = self.station_clock {
            if clock.boot_ms < last.boot_ms {
                let booted_later = clock.boot_unix_micros() - last.boot_unix_micros();
                if booted_later <= self.clock_skew_micros {
                    return;
                }
                // The setpoints waiting were dated on the old clock.
                self.waiting.clear();
                self.forget_station();
            }
        }
        self.station_clock = Some(clock);
        let wall_to_local = clock.boot_unix_micros() - unix_micros as i64;
        self.validity.trust(now + wall_to_local as f64 * 1e-6);
    }

    /// A ground station whose clock started again: counted, and everything learnt of the old
    /// one's clock forgotten (its offset, its last SYSTEM_TIME, the newest time of validity
    /// used), so the new one's setpoints are taken from the next on and its first SYSTEM_TIME
    /// does not count as a second restart.
    fn forget_station(&mut self) {
        self.gcs_restarts += 1;
        self.stale_run = (0, 0);
        self.validity.forget();
        self.station_clock = None;
        self.runtime.forget_validity();
    }

    /// Carries out one command: the framed COMMAND_ACK to its sender, and the messages to send
    /// right after it. Stream commands go to the telemetry streams ([`Streams::command`]);
    /// the rest to [`commands::execute`].
    fn command(&mut self, request: CommandRequest, unix_micros: u64) -> (Vec<u8>, Vec<MavMessage>) {
        let now = self.runtime.time();
        let stocked = match (
            self.faulted(request.command),
            &mut self.stock,
            request.command,
        ) {
            (Some(result), _, _) => Some(result),
            (None, Some(st), Some(MavCmd::MAV_CMD_DO_SET_MODE)) => {
                let result = st.set_mode(request.params, now);
                if result == MavResult::MAV_RESULT_ACCEPTED {
                    self.apply_stock_mode();
                }
                Some(result)
            }
            (None, Some(st), Some(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM))
                if request.params[0] == 1.0 && !self.runtime.armed() =>
            {
                st.arm_refusal(now)
            }
            (None, Some(st), Some(c)) => st.command(c, request.params),
            _ => None,
        };
        let streamed = match stocked {
            Some(result) => Some((result, Vec::new())),
            None if self.stock.is_some() => None,
            None => request
                .command
                .and_then(|c| self.streams.command(c, request.params)),
        };
        let (result, follow) = match streamed {
            Some((result, follow)) => {
                self.commands.count(result);
                (result, follow)
            }
            None => (
                commands::execute(
                    &mut self.runtime,
                    request.command,
                    request.params,
                    &mut self.commands,
                ),
                Vec::new(),
            ),
        };
        let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: request.command.unwrap_or_default(),
            result,
            progress: 0,
            result_param2: 0,
            target_system: request.from.system,
            target_component: request.from.component,
        });
        let frame = match request.command {
            Some(_) => self.framer.frame(&ack, unix_micros),
            // The dialect cannot hold the id: write it into the payload's first two bytes
            // (COMMAND_ACK's `command`, a little-endian u16).
            None => self.framer.frame_patched(
                &ack,
                |payload| payload[..2].copy_from_slice(&request.id.to_le_bytes()),
                unix_micros,
            ),
        };
        debug_assert!(result != MavResult::MAV_RESULT_IN_PROGRESS);
        (frame, follow)
    }

    /// Times the ground station's clock was seen to start again (a restarted ground
    /// station), after which its setpoints were taken anew.
    pub fn gcs_restarts(&self) -> u64 {
        self.gcs_restarts
    }

    /// Hands a setpoint that is due to the runtime, counting it if it is stale. A run of
    /// [`RESTART_RUN`] stale setpoints in a row, each newer than the one before, is a ground
    /// station whose clock started again: its setpoints are then taken from this one on.
    fn apply(&mut self, at: f64, sp: TargetSetpoint) {
        if self.runtime.on_setpoint(at, sp) == SetpointOutcome::Accepted {
            self.stale_run = (0, 0);
            return;
        }
        let (run, last) = self.stale_run;
        let run = if run > 0 && sp.time_of_validity_ms <= last {
            1
        } else {
            run + 1
        };
        self.stale_run = (run, sp.time_of_validity_ms);
        if run < RESTART_RUN {
            self.inbox.drops.stale += 1;
            return;
        }
        self.forget_station();
        let taken = self.runtime.on_setpoint(at, sp);
        debug_assert_eq!(taken, SetpointOutcome::Accepted);
    }

    /// Applies the waiting setpoints due by `t`, in the order they are due.
    fn release_due(&mut self, t: f64) {
        if self.waiting.is_empty() {
            return;
        }
        let (mut due, rest): (Vec<_>, Vec<_>) = self.waiting.drain(..).partition(|(d, _)| *d <= t);
        self.waiting = rest;
        due.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (at, sp) in due {
            self.apply(at, sp);
        }
    }

    /// Runs one internal step from [`VehicleNode::time`]: first what is due at its start
    /// (telemetry of the state there, so `time_boot_ms` matches the state; a heartbeat once a
    /// second and at once when the mode changes, so the ground station sees coasting and
    /// holding as they start; the other streams and requested messages, [`Streams`]), then
    /// the step. Appends the frames to send to `out`: the contract's four, the heartbeat, the
    /// rest.
    pub fn step(&mut self, unix_micros: u64, out: &mut Vec<Vec<u8>>) {
        self.poll_takeover(self.runtime.time());
        if self.stock.is_some() {
            self.step_stock(unix_micros, out);
            return;
        }
        self.release_due(self.runtime.time());
        let due = self.streams.due(self.runtime.time());
        let contract = if due.sample {
            Some(self.runtime.sample())
        } else if due.contract().contains(&true) {
            Some(self.runtime.peek())
        } else {
            None
        };
        if let Some(tel) = contract {
            for (msg, send) in tel.encode().into_iter().zip(due.contract()) {
                if send {
                    out.push(self.framer.frame(&msg, unix_micros));
                }
            }
        }
        if self.streams.take_heartbeat_request() {
            self.next_heartbeat = self.next_heartbeat.min(self.runtime.time());
        }
        let t = self.runtime.time();
        if t >= self.next_heartbeat || self.runtime.status() != self.reported {
            let periodic = t >= self.next_heartbeat;
            if periodic {
                self.next_heartbeat += 1.0 / HEARTBEAT_RATE_HZ;
            }
            self.reported = self.runtime.status();
            out.push(
                self.framer
                    .frame(&Heartbeat::Vehicle(self.reported).encode(), unix_micros),
            );
            // With the 1 Hz heartbeat, its own clock against the wall clock (SYSTEM_TIME, as
            // ArduPilot sends it): with synchronised wall clocks the ground station measures
            // the one-way delay from it (station/src/delay.rs).
            if periodic {
                out.push(
                    self.framer
                        .frame(&StationClock::at(t, unix_micros).encode(), unix_micros),
                );
            }
        }
        let polled = self.params.poll(&self.runtime, &self.streams);
        out.extend(polled.iter().map(|m| self.framer.frame(m, unix_micros)));
        let kinematics = self.kinematics();
        let rover = due.rover_messages(&self.home, &kinematics, self.system_id);
        out.extend(rover.iter().map(|m| self.framer.frame(m, unix_micros)));
        self.runtime.step();
        // A controller that ran away is braked and held by the runtime; it says so once, as
        // a CRITICAL STATUSTEXT (its heartbeat says CRITICAL from the next step on).
        if let Some(why) = self.runtime.take_divergence() {
            let text = format!("Diverged ({why}): braking and holding");
            tracing::error!(sysid = self.system_id, "{text}");
            let said = proto::rover::statustext(MavSeverity::MAV_SEVERITY_CRITICAL, &text, 1);
            out.extend(said.iter().map(|m| self.framer.frame(m, unix_micros)));
        }
    }

    /// [`VehicleNode::step`] of a stock profile: its heartbeat, STATUSTEXTs and streams, then
    /// the step.
    fn step_stock(&mut self, unix_micros: u64, out: &mut Vec<Vec<u8>>) {
        let t = self.runtime.time();
        let estimator = self
            .stock
            .as_mut()
            .map_or(Estimator::EXACT, |st| st.estimator(t));
        let kinematics = self.kinematics().estimated(&estimator);
        if let Some(law) = &mut self.runtime.vehicle_mut().controller_mut().px4_ackermann {
            // PX4's law steers by the heading its estimator gives it.
            law.heading_error = estimator.heading_offset;
        }
        let armed = self.runtime.armed();
        let st = self.stock.as_mut().expect("a stock profile");
        st.set_armed(armed);
        if st.poll(t).is_some() {
            self.apply_stock_mode();
        }
        let st = self.stock.as_mut().expect("a stock profile");
        let z = self.runtime.vehicle().zeta();
        let from_home = (z[0] - self.boot_point[0]).hypot(z[1] - self.boot_point[1]);
        if st.take_disarm() | st.rtl_landed(t, from_home) {
            self.runtime.set_armed(false);
            self.apply_stock_mode();
        }
        let armed = self.runtime.armed();
        let st = self.stock.as_mut().expect("a stock profile");
        let (due, heartbeat_requested) = st.due(t);
        let (no_fix, prearm_ok) = (st.no_fix(t), st.prearm_healthy(t));
        let state = (st.custom_mode(), armed);
        if heartbeat_requested || t >= self.next_heartbeat || state != self.stock_reported {
            if t >= self.next_heartbeat {
                self.next_heartbeat += 1.0 / HEARTBEAT_RATE_HZ;
            }
            self.stock_reported = state;
            out.push(self.framer.frame(&st.heartbeat(armed), unix_micros));
        }
        out.extend(
            st.take_texts()
                .iter()
                .map(|m| self.framer.frame(m, unix_micros)),
        );
        let wants = |m: Published| due.contains(&m);
        if wants(Published::LocalPositionNed) || wants(Published::Attitude) {
            let mut sample = self.runtime.sample();
            let k = Kinematics {
                velocity: sample.velocity,
                heading: sample.heading,
                ..Kinematics::default()
            }
            .estimated(&estimator);
            (sample.velocity, sample.heading) = (k.velocity, k.heading);
            // Its first two messages: LOCAL_POSITION_NED and ATTITUDE.
            let sent = [
                wants(Published::LocalPositionNed),
                wants(Published::Attitude),
            ];
            for (m, _) in sample.encode().iter().zip(sent).filter(|(_, send)| *send) {
                out.push(self.framer.frame(m, unix_micros));
            }
        }
        for m in &due {
            let msg = match m {
                Published::GlobalPositionInt => {
                    let mut m = rover::global_position_int(&self.home, &kinematics);
                    if let (true, MavMessage::GLOBAL_POSITION_INT(d)) = (no_fix, &mut m) {
                        // No GPS fix yet: ArduPilot sends zeros.
                        d.lat = 0;
                        d.lon = 0;
                    }
                    m
                }
                Published::GpsRawInt => rover::gps_raw_int(&self.home, &kinematics),
                Published::VfrHud => rover::vfr_hud(&self.home, &kinematics),
                Published::SysStatus => {
                    let mut m = rover::sys_status();
                    if let MavMessage::SYS_STATUS(d) = &mut m {
                        use proto::dialect::MavSysStatusSensor as S;
                        let bit = S::MAV_SYS_STATUS_PREARM_CHECK;
                        d.onboard_control_sensors_present |= bit;
                        d.onboard_control_sensors_enabled |= bit;
                        d.onboard_control_sensors_health.set(bit, prearm_ok);
                    }
                    m
                }
                _ => continue,
            };
            out.push(self.framer.frame(&msg, unix_micros));
        }
        let polled = self.params.poll(&self.runtime, &self.streams);
        out.extend(polled.iter().map(|m| self.framer.frame(m, unix_micros)));
        let z = self.runtime.vehicle().zeta();
        let here = [z[0], z[1]];
        let st = self.stock.as_mut().expect("a stock profile");
        let (change, msgs) = st.poll_fence(t, here);
        out.extend(msgs.iter().map(|m| self.framer.frame(m, unix_micros)));
        if change.is_some() {
            self.apply_stock_mode();
        }
        let st = self.stock.as_ref().expect("a stock profile");
        let limits = st.avoid_limits(here);
        self.runtime.vehicle_mut().controller_mut().stock.avoid = limits;
        self.runtime.step();
    }

    /// The state a map needs, at [`VehicleNode::time`] (the hand point, as LOCAL_POSITION_NED).
    /// Its velocity is the mean over the last telemetry period, as the contract's
    /// ([`VehicleRuntime::mean_rates`]).
    fn kinematics(&self) -> Kinematics {
        let z = self.runtime.vehicle().zeta();
        let (velocity, _) = self.runtime.mean_rates();
        Kinematics {
            time_boot_ms: (self.runtime.time() * 1000.0).round() as u32,
            position: [z[0], z[1]],
            velocity: [velocity.x, velocity.y],
            heading: self.runtime.vehicle().state().th,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::paper_robot;
    use proto::dialect::MavCmd;
    use proto::frame::{encode_v2, FrameParser};

    fn node_config() -> NodeConfig {
        NodeConfig {
            system_id: 2,
            autostart: true,
            ..NodeConfig::default()
        }
    }

    fn node() -> VehicleNode {
        VehicleNode::new(&paper_robot(1).unwrap(), &node_config(), 0)
    }

    fn decode(frames: &[Vec<u8>]) -> Vec<MavMessage> {
        frames
            .iter()
            .map(|b| RawFrame::parse(b).unwrap().decode().unwrap())
            .collect()
    }

    #[test]
    fn only_a_station_that_booted_later_counts_as_a_restart() {
        let key = SigningKey::from_passphrase("station clock test");
        let boot = 1_800_000_000_000_000u64;
        let mut n = VehicleNode::new(
            &paper_robot(1).unwrap(),
            &NodeConfig {
                signing_key: Some(key.clone()),
                ..node_config()
            },
            boot,
        );
        let mut station = Framer::new(255, 190, Some(Signer::new(key, 2)));
        let mut tell = |n: &mut VehicleNode, now: f64, clock: StationClock| {
            let unix = boot + (now * 1e6) as u64;
            let bytes = station.frame(&clock.encode(), unix);
            let frame = RawFrame::parse(&bytes).unwrap();
            assert!(n.on_frame(now, &frame, unix).authentic);
        };
        // A station that booted with the vehicle.
        let clock = |now: f64| StationClock::at(now, boot + (now * 1e6) as u64);
        tell(&mut n, 5.0, clock(5.0));
        tell(&mut n, 6.0, clock(6.0));
        // Its word of 5.5 s, held back and handed over late: the same station, no restart.
        tell(&mut n, 6.2, clock(5.5));
        assert_eq!(n.gcs_restarts(), 0);
        // A new station, booted at 6.5 s: its clock went back and it booted later.
        tell(&mut n, 7.0, StationClock::at(0.5, boot + 7_000_000));
        assert_eq!(n.gcs_restarts(), 1);
        tell(&mut n, 8.0, StationClock::at(1.5, boot + 8_000_000));
        assert_eq!(n.gcs_restarts(), 1);
    }

    #[test]
    fn first_step_sends_telemetry_and_a_heartbeat_then_telemetry_every_20_ms() {
        let mut n = node();
        let mut out = Vec::new();
        n.step(0, &mut out);
        let msgs = decode(&out);
        assert_eq!(
            msgs.len(),
            10,
            "four telemetry messages, a heartbeat with the vehicle's clock and, at step 0, every other stream"
        );
        assert!(matches!(msgs[4], MavMessage::HEARTBEAT(_)));
        assert!(matches!(msgs[5], MavMessage::SYSTEM_TIME(_)));
        assert!(matches!(msgs[6], MavMessage::GLOBAL_POSITION_INT(_)));
        out.clear();
        for _ in 0..19 {
            n.step(0, &mut out);
        }
        assert!(out.is_empty());
        n.step(0, &mut out);
        assert_eq!(out.len(), 4);
        // One sequence counter for everything sent.
        let seqs: Vec<u8> = out
            .iter()
            .map(|b| RawFrame::parse(b).unwrap().seq())
            .collect();
        assert_eq!(seqs, vec![10, 11, 12, 13]);
    }

    /// The contract's four messages, byte for byte, as the runtime's own 50 Hz schedule
    /// makes them (what the node sent before it had streams), and the map's messages at their
    /// rates, stamped with a contract sample's time_boot_ms.
    #[test]
    fn default_streams_keep_the_contract_bytes() {
        let mut n = node();
        let mut reference = VehicleRuntime::new(&paper_robot(1).unwrap(), RuntimeConfig::default());
        let sp = TargetSetpoint {
            time_of_validity_ms: 0,
            target_system: 2,
            position: [0.5, 1.5],
            velocity: [0.2, 0.0],
        };
        reference.on_setpoint(0.0, sp);
        n.apply(0.0, sp);
        let mut counts = std::collections::BTreeMap::<String, usize>::new();
        let mut contract_times = Vec::new();
        let mut out = Vec::new();
        for _ in 0..2000 {
            out.clear();
            n.step(0, &mut out);
            let want: Vec<MavMessage> = reference
                .telemetry()
                .map(|t| t.encode())
                .unwrap_or_default();
            reference.step();
            let msgs = decode(&out);
            let contract: Vec<MavMessage> = msgs
                .iter()
                .filter(|m| {
                    matches!(
                        m,
                        MavMessage::LOCAL_POSITION_NED(_)
                            | MavMessage::ATTITUDE(_)
                            | MavMessage::POSITION_TARGET_LOCAL_NED(_)
                            | MavMessage::DEBUG_VECT(_)
                    )
                })
                .cloned()
                .collect();
            assert_eq!(contract, want, "at {} s", n.time());
            if let Some(MavMessage::LOCAL_POSITION_NED(d)) = want.first() {
                contract_times.push(d.time_boot_ms);
            }
            for m in &msgs {
                let name = format!("{m:?}");
                *counts
                    .entry(name.split('(').next().unwrap().to_string())
                    .or_default() += 1;
                if let MavMessage::GLOBAL_POSITION_INT(d) = m {
                    assert!(contract_times.last() == Some(&d.time_boot_ms), "{d:?}");
                }
            }
        }
        // Heartbeats (1 Hz and at every mode change) and the clock with them are not a stream.
        let counts: Vec<(&str, usize)> = counts
            .iter()
            .filter(|(k, _)| k.as_str() != "HEARTBEAT" && k.as_str() != "SYSTEM_TIME")
            .map(|(k, v)| (k.as_str(), *v))
            .collect();
        assert_eq!(
            counts,
            [
                ("ATTITUDE", 100),
                ("DEBUG_VECT", 100),
                ("GLOBAL_POSITION_INT", 20),
                ("GPS_RAW_INT", 10),
                ("LOCAL_POSITION_NED", 100),
                ("POSITION_TARGET_LOCAL_NED", 100),
                ("SYS_STATUS", 2),
                ("VFR_HUD", 8),
            ]
        );
    }

    /// GLOBAL_POSITION_INT (and VFR_HUD, from the same [`Kinematics`]) reports the velocity
    /// the contract's LOCAL_POSITION_NED does: the mean over the telemetry period, not the
    /// state's own at that step, which on a turn alternates with the explicit law's chattering
    /// (the hand velocity turned by about +-0.03 rad here, 0.9 cm/s at 0.3 m/s).
    #[test]
    fn map_velocity_is_the_contract_mean_not_one_step_of_the_chattering() {
        let (r, v) = (1.5, 0.3);
        for phase in [0u64, 1] {
            let mut n = node();
            let (mut worst, mut seen, mut lpn) = (0.0f64, 0, None);
            let mut out = Vec::new();
            for k in 0..12_000u64 {
                if k % 20 == phase {
                    let t = n.time();
                    let a = v / r * t;
                    let sp = TargetSetpoint {
                        time_of_validity_ms: (t * 1000.0).round() as u32,
                        target_system: 2,
                        position: [r * a.sin(), r - r * a.cos()],
                        velocity: [v * a.cos(), v * a.sin()],
                    };
                    n.apply(t, sp);
                }
                out.clear();
                n.step(0, &mut out);
                for m in decode(&out) {
                    match m {
                        MavMessage::LOCAL_POSITION_NED(d) => lpn = Some(d),
                        MavMessage::GLOBAL_POSITION_INT(g) if k >= 6_000 => {
                            let d = lpn.as_ref().expect("contract telemetry first");
                            assert_eq!(d.time_boot_ms, g.time_boot_ms);
                            let (vx, vy) = (f64::from(g.vx) / 100.0, f64::from(g.vy) / 100.0);
                            let e = (vx - f64::from(d.vx)).hypot(vy - f64::from(d.vy));
                            worst = worst.max(e);
                            seen += 1;
                        }
                        _ => {}
                    }
                }
            }
            assert!(seen >= 50, "{seen} GLOBAL_POSITION_INT");
            // Within the centimetre-per-second quantisation of GLOBAL_POSITION_INT.
            assert!(
                worst <= 0.0071,
                "setpoints on steps {phase} mod 20: map velocity off by {worst} m/s"
            );
        }
    }

    #[test]
    fn setpoints_and_timesync_from_the_ground_station_only() {
        let mut n = node();
        let sp = TargetSetpoint {
            time_of_validity_ms: 10,
            target_system: 2,
            position: [0.0, 1.0],
            velocity: [0.0, 0.0],
        }
        .encode();
        let frame = |m: &MavMessage, sysid: u8| {
            let mut p = FrameParser::new();
            p.push(&encode_v2(m, sysid, 190, 0));
            p.next_frame().unwrap()
        };
        assert!(n.on_frame(0.0, &frame(&sp, 255), 0).authentic);
        assert!(!n.on_frame(0.0, &frame(&sp, 254), 0).authentic);
        assert_eq!((n.setpoints(), n.drops().wrong_sender), (1, 1));
        let reply = n.on_frame(0.5, &frame(&proto::contract::timesync_request(7), 255), 0);
        match &decode(&reply.replies)[..] {
            [MavMessage::TIMESYNC(d)] => assert_eq!((d.tc1, d.ts1), (500_000_001, 7)),
            other => panic!("expected one TIMESYNC answer, got {other:?}"),
        }
    }

    // ---- arming, modes and commands ----

    fn booted(autostart: bool) -> VehicleNode {
        VehicleNode::new(
            &paper_robot(1).unwrap(),
            &NodeConfig {
                system_id: 2,
                autostart,
                operators: vec![245],
                ..NodeConfig::default()
            },
            0,
        )
    }

    fn raw(m: &MavMessage, sysid: u8, compid: u8) -> RawFrame {
        RawFrame::parse(&encode_v2(m, sysid, compid, 0)).unwrap()
    }

    fn long(command: MavCmd, p: [f32; 7], target: (u8, u8)) -> MavMessage {
        MavMessage::COMMAND_LONG(proto::dialect::COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: target.0,
            target_component: target.1,
            confirmation: 0,
        })
    }

    fn arm(v: f32) -> MavMessage {
        long(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [v, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            (2, 1),
        )
    }

    fn set_mode(base: f32, custom: f32) -> MavMessage {
        long(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [base, custom, 0.0, 0.0, 0.0, 0.0, 0.0],
            (2, 1),
        )
    }

    /// Sends `m` from (sysid, compid) and returns the one COMMAND_ACK it gets, raw: (command
    /// id, result, target system, target component).
    fn ack_of(n: &mut VehicleNode, m: &MavMessage, sysid: u8, compid: u8) -> (u16, u8, u8, u8) {
        let t = n.time();
        let r = n.on_frame(t, &raw(m, sysid, compid), 0);
        assert_eq!(r.replies.len(), 1, "exactly one answer to {m:?}");
        let f = RawFrame::parse(&r.replies[0]).unwrap();
        assert_eq!(f.msgid(), 77, "a COMMAND_ACK");
        let mut p = [0u8; 10];
        p[..f.payload().len()].copy_from_slice(f.payload());
        (u16::from_le_bytes([p[0], p[1]]), p[2], p[8], p[9])
    }

    fn run(n: &mut VehicleNode, seconds: f64) -> Vec<MavMessage> {
        let mut out = Vec::new();
        let end = n.time() + seconds;
        while n.time() < end - 1e-9 {
            n.step(0, &mut out);
        }
        decode(&out)
    }

    fn heartbeats(msgs: &[MavMessage]) -> Vec<VehicleStatus> {
        msgs.iter()
            .filter_map(|m| match Heartbeat::decode(m) {
                Ok(Heartbeat::Vehicle(s)) if matches!(m, MavMessage::HEARTBEAT(_)) => Some(s),
                _ => None,
            })
            .collect()
    }

    const ACCEPTED: u8 = MavResult::MAV_RESULT_ACCEPTED as u8;
    const DENIED: u8 = MavResult::MAV_RESULT_DENIED as u8;
    const UNSUPPORTED: u8 = MavResult::MAV_RESULT_UNSUPPORTED as u8;

    #[test]
    fn boots_disarmed_in_hold_and_does_not_move_under_the_paper_disturbance() {
        let mut n = booted(false);
        let start = *n.vehicle().state();
        let msgs = run(&mut n, 5.0);
        assert_eq!(
            n.status(),
            VehicleStatus::new(FlightMode::Hold, false, VehicleMode::Holding)
        );
        // Exactly where it started: the paper disturbance pushes on an armed robot (robot 1's
        // is never zero), not on a braked one.
        let end = *n.vehicle().state();
        assert_eq!((end.x, end.y, end.th), (start.x, start.y, start.th));
        assert_eq!((end.v, end.w), (0.0, 0.0));
        let hb = heartbeats(&msgs);
        assert_eq!(hb.len(), 5, "one a second");
        assert!(hb.iter().all(|s| !s.armed && s.mode == FlightMode::Hold));
        // Setpoints pass the inbox but move nothing.
        let sp = TargetSetpoint {
            time_of_validity_ms: 10,
            target_system: 2,
            position: [3.0, 3.0],
            velocity: [1.0, 0.0],
        };
        assert!(
            n.on_frame(n.time(), &raw(&sp.encode(), 255, 190), 0)
                .authentic
        );
        run(&mut n, 0.5);
        assert_eq!(*n.vehicle().state(), end);
        // The same robot armed from the start is pushed off its spot by that disturbance
        // while holding: so the test above could fail.
        let mut armed = booted(true);
        run(&mut armed, 5.0);
        assert_ne!(*armed.vehicle().state(), start);
    }

    #[test]
    fn autostart_is_armed_in_formation() {
        let n = booted(true);
        assert_eq!(n.status(), VehicleStatus::formation(VehicleMode::Holding));
    }

    #[test]
    fn arm_and_set_mode_are_acknowledged_to_the_sender_and_heartbeats_follow_at_once() {
        let mut n = booted(false);
        run(&mut n, 0.1);
        assert_eq!(
            ack_of(&mut n, &arm(1.0), 255, 190),
            (400, ACCEPTED, 255, 190)
        );
        // The next step reports it, not the next second.
        let hb = heartbeats(&run(&mut n, 0.001));
        assert_eq!(
            hb,
            vec![VehicleStatus::new(
                FlightMode::Hold,
                true,
                VehicleMode::Holding
            )]
        );
        assert_eq!(
            ack_of(&mut n, &set_mode(1.0, 15.0), 245, 190),
            (176, ACCEPTED, 245, 190),
            "from an operator"
        );
        let hb = heartbeats(&run(&mut n, 0.001));
        assert_eq!(hb.len(), 1);
        assert_eq!((hb[0].mode, hb[0].armed), (FlightMode::Formation, true));
        // Again: already there, still ACCEPTED, no change to report.
        assert_eq!(ack_of(&mut n, &arm(1.0), 255, 190).1, ACCEPTED);
        assert!(heartbeats(&run(&mut n, 0.001)).is_empty());
        assert_eq!(ack_of(&mut n, &arm(0.0), 255, 190).1, ACCEPTED);
        assert!(!n.status().armed);
        assert_eq!(n.commands().accepted, 4);
    }

    #[test]
    fn formation_follows_setpoints_and_hold_holds_where_it_began() {
        let mut n = booted(false);
        ack_of(&mut n, &arm(1.0), 255, 190);
        ack_of(&mut n, &set_mode(1.0, 15.0), 255, 190);
        let feed = |n: &mut VehicleNode, seconds: f64| {
            let end = n.time() + seconds;
            let mut out = Vec::new();
            while n.time() < end - 1e-9 {
                let t = n.time();
                if ((t * 1000.0).round() as u64).is_multiple_of(20) {
                    let sp = TargetSetpoint {
                        time_of_validity_ms: (t * 1000.0).round() as u32,
                        target_system: 2,
                        position: [-1.0 + 0.2 * t, 1.0],
                        velocity: [0.2, 0.0],
                    };
                    n.on_frame(t, &raw(&sp.encode(), 255, 190), 0);
                }
                n.step(0, &mut out);
            }
        };
        feed(&mut n, 3.0);
        assert_eq!(n.mode(), VehicleMode::Tracking);
        let x = n.vehicle().zeta()[0];
        assert!(x > -0.6, "follows the setpoints: x = {x}");
        ack_of(&mut n, &set_mode(1.0, 4.0), 255, 190);
        let held = n.vehicle().zeta();
        feed(&mut n, 3.0);
        assert_eq!(n.status().label(), "hold");
        let z = n.vehicle().zeta();
        // Braked from 0.2 m/s onto the point where HOLD began, setpoints ignored.
        assert!(
            (z[0] - held[0]).abs() < 0.05 && (z[1] - held[1]).abs() < 0.05,
            "{z:?} vs {held:?}"
        );
        assert!(z[2].abs() < 0.01 && z[3].abs() < 0.01);
        // Back to FORMATION: tracking the fresh setpoints again.
        ack_of(&mut n, &set_mode(1.0, 15.0), 255, 190);
        feed(&mut n, 0.1);
        assert_eq!(n.mode(), VehicleMode::Tracking);
    }

    #[test]
    fn disarming_a_moving_vehicle_stops_it_at_once_where_it_is() {
        let mut n = booted(true);
        let sp = TargetSetpoint {
            time_of_validity_ms: 0,
            target_system: 2,
            position: [1.0, 1.0],
            velocity: [0.0, 0.0],
        };
        n.on_frame(0.0, &raw(&sp.encode(), 255, 190), 0);
        run(&mut n, 0.5);
        assert!(n.vehicle().state().v.abs() > 0.05, "moving");
        ack_of(&mut n, &arm(0.0), 255, 190);
        run(&mut n, 0.001);
        let stopped = *n.vehicle().state();
        assert_eq!((stopped.v, stopped.w), (0.0, 0.0));
        run(&mut n, 2.0);
        assert_eq!(*n.vehicle().state(), stopped);
        assert_eq!(n.status().label(), "disarmed");
    }

    #[test]
    fn every_command_gets_exactly_one_ack_with_the_result_the_protocol_says() {
        let mut n = booted(false);
        let cases: Vec<(MavMessage, u16, u8)> = vec![
            (arm(f32::NAN), 400, DENIED),
            (arm(2.0), 400, DENIED),
            (arm(f32::INFINITY), 400, DENIED),
            (set_mode(f32::NAN, 4.0), 176, DENIED),
            (set_mode(1.0, f32::NAN), 176, DENIED),
            (set_mode(0.0, 4.0), 176, DENIED),
            (set_mode(1.0, 3.0), 176, DENIED),
            (set_mode(1.0, 4.5), 176, DENIED),
            (
                long(MavCmd::MAV_CMD_NAV_TAKEOFF, [0.0; 7], (2, 1)),
                22,
                UNSUPPORTED,
            ),
            (
                long(MavCmd::MAV_CMD_NAV_TAKEOFF, [f32::NAN; 7], (0, 0)),
                22,
                UNSUPPORTED,
            ),
        ];
        for (m, id, result) in &cases {
            let (cmd, res, ts, tc) = ack_of(&mut n, m, 255, 190);
            assert_eq!((cmd, res, ts, tc), (*id, *result, 255, 190), "{m:?}");
        }
        assert_eq!(
            n.status(),
            VehicleStatus::new(FlightMode::Hold, false, VehicleMode::Holding),
            "nothing refused changed anything"
        );
        // COMMAND_INT carries the same commands.
        let int = MavMessage::COMMAND_INT(proto::dialect::COMMAND_INT_DATA {
            param1: 1.0,
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            target_system: 2,
            target_component: 1,
            ..Default::default()
        });
        assert_eq!(ack_of(&mut n, &int, 255, 190), (400, ACCEPTED, 255, 190));
        assert!(n.status().armed);
        // An id the dialect does not know: UNSUPPORTED, with that id in the ACK.
        for (msg, id) in [(arm(1.0), 76u32), (int.clone(), 75)] {
            let bytes = proto::frame::encode_v2_patched(&msg, 255, 190, 0, |p| {
                p[28..30].copy_from_slice(&54_321u16.to_le_bytes())
            });
            let f = RawFrame::parse(&bytes).unwrap();
            assert_eq!(f.msgid(), id);
            assert!(f.decode().is_err(), "the typed decoder refuses it");
            let t = n.time();
            let r = n.on_frame(t, &f, 0);
            let ack = RawFrame::parse(&r.replies[0]).unwrap();
            assert_eq!(r.replies.len(), 1);
            assert_eq!(&ack.payload()[..3], &[0x31, 0xD4, UNSUPPORTED]);
        }
        let c = n.commands();
        assert_eq!(
            (c.accepted, c.denied, c.unsupported, c.non_finite),
            (1, 8, 4, 4)
        );
    }

    #[test]
    fn commands_from_strangers_or_for_others_are_dropped_and_counted() {
        let mut n = booted(false);
        let t = n.time();
        let drops_before = n.drops();
        for (m, sysid) in [
            (arm(1.0), 200),
            (
                long(
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    (3, 1),
                ),
                255,
            ),
            (
                long(
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    (2, 2),
                ),
                255,
            ),
        ] {
            let r = n.on_frame(t, &raw(&m, sysid, 190), 0);
            assert!(r.replies.is_empty() && !r.authentic && r.operator.is_none());
        }
        let d = n.drops();
        assert_eq!(
            (
                d.wrong_sender - drops_before.wrong_sender,
                d.not_for_us - drops_before.not_for_us
            ),
            (1, 2)
        );
        // Setpoints stay the ground station's, even from an operator.
        let sp = TargetSetpoint {
            time_of_validity_ms: 10,
            target_system: 2,
            position: [0.0, 0.0],
            velocity: [0.0, 0.0],
        };
        assert!(n
            .on_frame(t, &raw(&sp.encode(), 245, 190), 0)
            .operator
            .is_none());
        assert_eq!(n.drops().wrong_sender, 2);
        assert!(!n.status().armed);
        // Broadcast is for us.
        let r = n.on_frame(
            t,
            &raw(
                &long(
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    (0, 0),
                ),
                245,
                190,
            ),
            0,
        );
        assert_eq!(r.operator, Some(245));
        assert!(n.status().armed);
    }

    #[test]
    fn with_signing_commands_must_be_signed_and_replays_are_refused() {
        let key = proto::signing::SigningKey::from_passphrase("formation");
        let cfg = NodeConfig {
            system_id: 2,
            signing_key: Some(key.clone()),
            operators: vec![245],
            ..NodeConfig::default()
        };
        const NOW: u64 = 1_800_000_000_000_000;
        let mut n = VehicleNode::new(&paper_robot(1).unwrap(), &cfg, NOW);
        let unsigned = raw(&arm(1.0), 245, 190);
        assert!(n.on_frame(0.0, &unsigned, NOW).replies.is_empty());
        let mut op = Signer::new(key, 3);
        let signed = RawFrame::parse(&op.encode_signed(&arm(1.0), 245, 190, 0, NOW + 10)).unwrap();
        assert_eq!(n.on_frame(0.0, &signed, NOW + 20).replies.len(), 1);
        assert!(n.status().armed);
        assert!(
            n.on_frame(0.0, &signed, NOW + 30).replies.is_empty(),
            "replay"
        );
        let d = n.drops().signature;
        assert_eq!((d.unsigned, d.replay), (1, 1));
    }

    #[test]
    fn set_mode_message_switches_the_mode_without_an_answer() {
        #[allow(deprecated)]
        let m = |base: u8, custom: u32| {
            MavMessage::SET_MODE(proto::dialect::SET_MODE_DATA {
                custom_mode: custom,
                target_system: 2,
                base_mode: proto::dialect::MavModeFlag::from_bits_truncate(base),
            })
        };
        let mut n = booted(false);
        let t = n.time();
        assert!(n
            .on_frame(t, &raw(&m(1, 15), 255, 190), 0)
            .replies
            .is_empty());
        assert_eq!(n.status().mode, FlightMode::Formation);
        n.on_frame(t, &raw(&m(0, 4), 255, 190), 0);
        n.on_frame(t, &raw(&m(1, 7), 255, 190), 0);
        assert_eq!(n.status().mode, FlightMode::Formation);
        let c = n.commands();
        assert_eq!((c.set_mode, c.set_mode_refused), (1, 2));
    }
}
