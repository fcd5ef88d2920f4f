//! Vehicles that are not ours, as a pure core: an external leader (any MAVLink vehicle, driven
//! by a person or by its own autopilot) and stock followers (ArduPilot Rover, PX4) report only
//! the standard messages, not the four of our contract. [`StandardTelemetry`] turns them into
//! state samples the ground station can predict from, and [`StreamRequests`] asks each vehicle
//! for the messages it needs at the rate it needs.
//!
//! **Samples.** The position comes from GLOBAL_POSITION_INT, mapped about the scenario's
//! `home` (x north, y east, [`proto::rover::Home::to_local`]), or from LOCAL_POSITION_NED
//! (whose origin must then be the scenario's); the heading from ATTITUDE's yaw when one of
//! about the same instant is at hand, else GLOBAL_POSITION_INT's `hdg`, else the direction of
//! motion. One sample per position message.
//!
//! **Time.** Each sample is put on the ground station's clock by a jitter-correcting estimate
//! of the offset between the vehicle's `time_boot_ms` and the station's clock:
//! `arrival - time_boot_ms` is that offset plus the sample's latency, so its smallest value
//! over the last [`OFFSET_WINDOW`] seconds is the offset plus the fastest latency seen
//! (the form of ArduPilot's `JitterCorrection`, which `AP_Follow` uses for the same purpose).
//! The window lets the estimate follow a slow drift between the two clocks (a minimum over all
//! time could only go down). A sample's station time is `time_boot_ms + offset`, so its
//! measured age at arrival is how much later than the fastest one it came, and the ground
//! station extrapolates it over that age plus the link delay. What no one-way estimate can see
//! is the fixed part of the latency: the horizon counts from the fastest delivery.
//!
//! **Gates.** A sample that fails one never reaches the predictor (nor the offset estimate),
//! and is counted by reason:
//! - `repeat`: the same `time_boot_ms` as the last sample taken, or a moving vehicle (at least
//!   [`REPEAT_MOTION`] of travel expected) whose position and velocity did not change at all;
//! - `backwards`: a `time_boot_ms` before the last sample's;
//! - `future`: a time more than [`FUTURE_LIMIT`] ahead of its arrival on the station's clock
//!   (a clock does not run ahead: taking it would make every genuine sample look old);
//! - `no_fix`: GLOBAL_POSITION_INT at latitude and longitude 0, what ArduPilot sends before its
//!   GPS and EKF have a position;
//! - `teleport`: a position farther than [`TELEPORT_SLACK`] + a/2 dt² from where the last
//!   sample's and this one's mean velocity put it (a = [`MAX_ACCEL`]), or a velocity that
//!   changed by more than [`VELOCITY_SLACK`] + a dt.
//!
//! A sample that stops coming is not gated here: the ground station's leader staleness then
//! withholds the followers' setpoints, so they hold. Gated samples that agree with each other
//! (each passing the teleport test against the one before) over at least [`REANCHOR_AFTER`] of
//! their own clock are a new track, not a glitch: a vehicle that restarted (`backwards`) or
//! whose position estimate was reset (`teleport`), or whose clock stepped forward (`future`,
//! provided it then runs at the station's rate, [`CLOCK_AGREE`]). The adapter then starts
//! again from them (`Anchored`); until then, the followers hold.
//!
//! **Streams.** [`StreamRequests`] sends `MAV_CMD_SET_MESSAGE_INTERVAL` (COMMAND_LONG) for each
//! wanted message in turn, one outstanding at a time since a COMMAND_ACK does not say which
//! message it answers, retried as the commander retries ([`crate::commander::RETRY_BASE`] plus
//! twice the link delay) until acknowledged. A rate the vehicle refuses (ArduPilot DENIES an
//! interval shorter than 0.8 of its scheduler's loop period: "Requested rate for message ID 33
//! too fast. Increase SCHED_LOOP_RATE"; at Rover's 50 Hz loop, 40 Hz is its fastest) is asked
//! again at half the rate, down to [`MIN_STREAM_RATE`]; the rate accepted is kept
//! (`granted`). A vehicle that answers UNSUPPORTED, or gives no answer to [`NO_ANSWER_AFTER`]
//! tries, gets `REQUEST_DATA_STREAM` instead (older ArduPilot), for the streams that carry the
//! wanted messages, [`FALLBACK_SENDS`] times (it has no answer).
//!
//! What each wanted message actually arrives at is measured ([`StreamRate`]: over the last
//! [`RATE_WINDOWS`] seconds and over the run), whatever was granted: a firmware can accept a
//! rate and send less. One that stays below half its granted rate for [`RATE_WINDOWS`] seconds
//! (a firmware that reset its streams) is asked again, at most [`REREQUESTS`] times.
//!
//! Time: `now`/`arrival` are seconds on the ground station's clock. Nothing here reads a clock.

use crate::commander::{count_try, due, earliest, result_name, retry_period, NO_ANSWER_AFTER};
use crate::schema::{PositionSource, ATTITUDE_ID, GLOBAL_POSITION_INT_ID, LOCAL_POSITION_NED_ID};
use proto::contract::{VehicleTelemetry, VEHICLE_COMPONENT_ID};
#[allow(deprecated)] // REQUEST_DATA_STREAM: what older ArduPilot understands
use proto::dialect::{
    MavCmd, MavDataStream, MavResult, COMMAND_LONG_DATA, REQUEST_DATA_STREAM_DATA,
};
use proto::rover::Home;
use proto::MavMessage;
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};

/// Window of the clock-offset estimate [s]: long enough to hold a sample that came with the
/// link's fastest latency, short enough to follow a drift of the vehicle's clock (100 ppm is
/// 1 ms over 10 s).
pub const OFFSET_WINDOW: f64 = 10.0;
/// How many half windows' minima the drift is measured across (the slope from the oldest to
/// the newest: 15 s).
const DRIFT_SEGMENTS: usize = 4;
/// Most entries the offset estimate keeps (its deque holds only increasing offsets, so this
/// is never reached at sane rates; it bounds memory whatever arrives).
const OFFSET_ENTRIES: usize = 4096;
/// A sample dated more than this ahead of its arrival is refused as `future` [s].
pub const FUTURE_LIMIT: f64 = 1.0;
/// Position slack of the teleport gate [m]: what an estimator's correction may move a rover
/// between two samples beyond its velocity.
pub const TELEPORT_SLACK: f64 = 2.0;
/// Velocity slack of the teleport gate [m/s].
pub const VELOCITY_SLACK: f64 = 1.0;
/// Largest acceleration of a rover the gates allow [m/s^2].
pub const MAX_ACCEL: f64 = 10.0;
/// A moving vehicle expected to travel at least this between two samples [m] whose position
/// and velocity are bit-identical is repeating itself (at a smaller expected travel the
/// position's quantisation, 1e-7 degree, can legitimately leave it unchanged).
pub const REPEAT_MOTION: f64 = 0.05;
/// Gated samples agreeing with each other over this much of their clock are a new track [s].
pub const REANCHOR_AFTER: f64 = 1.0;
/// ATTITUDE within this of a position sample gives its heading [ms].
const HEADING_WITHIN_MS: i64 = 500;
/// How often REQUEST_DATA_STREAM is sent, having no acknowledgement.
pub const FALLBACK_SENDS: u32 = 3;
/// The lowest rate a refused SET_MESSAGE_INTERVAL is asked again at [Hz]: below it the
/// message is left at the vehicle's own rate.
pub const MIN_STREAM_RATE: f64 = 1.0;
/// Seconds (one-second windows) over which a stream's delivered rate is measured.
pub const RATE_WINDOWS: usize = 5;
/// How often a vehicle whose streams come at less than half the rate granted is asked again.
pub const REREQUESTS: u32 = 3;

/// How fast a vehicle's clock may run slow against the station's and still count as on time
/// [s per s]: a SITL whose simulated clock falls 1-3 % behind wall time under load (PX4's SIH
/// measured 0.987-0.991) is a vehicle with a slow clock, not a ground station that cannot keep
/// up.
pub const VEHICLE_CLOCK_DRIFT: f64 = 0.05;

/// One state sample of a vehicle, on the ground station's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateSample {
    /// The vehicle's own time of the sample [ms since boot].
    pub time_boot_ms: u32,
    /// When it was taken, on the station's clock [s].
    pub time: f64,
    /// When it arrived [s, station clock].
    pub arrival: f64,
    /// Position (x north, y east) [m].
    pub position: [f64; 2],
    /// Velocity [m/s].
    pub velocity: [f64; 2],
    /// Heading [rad] from x (north) toward y (east).
    pub heading: f64,
    /// How fast its direction of motion turns [rad/s]: ATTITUDE's yawspeed of about the
    /// same instant, else the change of heading since the last sample, else 0. The ground
    /// station extrapolates the sample along this turn over its age
    /// ([`crate::ground`]'s `zeta_at`).
    pub turn_rate: f64,
}

impl StateSample {
    /// How old it was when it arrived [s] (>= 0).
    pub fn age(&self) -> f64 {
        self.arrival - self.time
    }

    /// As the ground station keeps a vehicle's telemetry: position, velocity and heading;
    /// what only our vehicles report (target, Omega, sliding variable) is zero.
    pub fn telemetry(&self) -> VehicleTelemetry {
        VehicleTelemetry {
            time_boot_ms: self.time_boot_ms,
            position: self.position,
            velocity: self.velocity,
            heading: self.heading,
            turn_rate: self.turn_rate,
            ..VehicleTelemetry::default()
        }
    }
}

/// Why a sample was refused (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Gate {
    /// A position jump inconsistent with the velocity and the time.
    Teleport,
    /// The same time, or a moving vehicle whose sample did not change.
    Repeat,
    /// Time went backwards.
    Backwards,
    /// Time far in the future.
    Future,
    /// GLOBAL_POSITION_INT at latitude and longitude 0: no position yet (ArduPilot sends
    /// these until its GPS and EKF have a fix).
    NoFix,
}

impl Gate {
    /// Its name in logs and reports.
    pub fn name(self) -> &'static str {
        match self {
            Gate::Teleport => "teleport",
            Gate::Repeat => "repeat",
            Gate::Backwards => "backwards",
            Gate::Future => "future",
            Gate::NoFix => "no_fix",
        }
    }
}

/// What one message did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Intake {
    /// Not a position message (ATTITUDE is kept for the heading; anything else is ignored).
    Nothing,
    /// A sample, taken.
    Sample(StateSample),
    /// A sample that starts a track: the first one (`None`), or the end of a run of samples
    /// gated for this reason that agreed with each other (a restart, a reset of the position
    /// estimate). The clock offset starts again with a restart.
    Anchored(StateSample, Option<Gate>),
    /// A sample refused.
    Gated(Gate),
}

/// Samples taken and refused, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct GateCounters {
    /// Samples taken.
    pub accepted: u64,
    /// Refused: position jump.
    pub teleport: u64,
    /// Refused: repeated sample.
    pub repeat: u64,
    /// Refused: time went backwards.
    pub backwards: u64,
    /// Refused: time far in the future.
    pub future: u64,
    /// Refused: no position yet (latitude and longitude 0).
    pub no_fix: u64,
    /// Tracks started again from gated samples that agreed with each other.
    pub reanchored: u64,
}

impl GateCounters {
    fn count(&mut self, gate: Gate) {
        match gate {
            Gate::Teleport => self.teleport += 1,
            Gate::Repeat => self.repeat += 1,
            Gate::Backwards => self.backwards += 1,
            Gate::Future => self.future += 1,
            Gate::NoFix => self.no_fix += 1,
        }
    }
}

/// The jitter-correcting estimate of `station time - vehicle time`: the smallest
/// `arrival - time_boot_ms` over the last [`OFFSET_WINDOW`] seconds of arrivals (a monotonic
/// deque, so each observation costs O(1) amortised), carried forward along the clocks'
/// drift. A vehicle clock that runs slow (a SITL under load: 1 % measured on PX4's SIH) makes
/// the offset grow, so the window's minimum is its oldest sample's, behind by the drift over
/// the window (10 s at 1 % is 0.1 s, which dates every sample that much early and puts a rover
/// at 0.6 m/s 6 cm ahead of where it was). The drift is the slope between the minima of
/// the last few half windows, at most [`VEHICLE_CLOCK_DRIFT`] either way, and
/// the minimum is moved along it from its arrival to the latest one.
#[derive(Debug, Clone, Default)]
pub struct ClockOffset {
    /// (arrival, offset), offsets increasing from front to back; the front is the minimum.
    entries: VecDeque<(f64, f64)>,
    /// The current half window's start and its smallest (arrival, offset).
    segment: Option<(f64, (f64, f64))>,
    /// The last completed half windows' smallest (arrival, offset), oldest first (at most
    /// [`DRIFT_SEGMENTS`]).
    previous: VecDeque<(f64, f64)>,
    /// The drift estimate [s per s].
    drift: f64,
    /// The latest arrival [s].
    latest: f64,
}

impl ClockOffset {
    /// Adds the offset `offset` [s] seen at `arrival` [s].
    pub fn observe(&mut self, arrival: f64, offset: f64) {
        self.latest = arrival;
        match &mut self.segment {
            Some((start, min)) if arrival - *start < OFFSET_WINDOW / 2.0 => {
                if offset < min.1 {
                    *min = (arrival, offset);
                }
            }
            _ => {
                if let Some((_, done)) = self.segment {
                    if let Some(first) = self.previous.front() {
                        let limit = VEHICLE_CLOCK_DRIFT;
                        let slope = (done.1 - first.1) / (done.0 - first.0).max(1e-3);
                        if slope.is_finite() {
                            self.drift = slope.clamp(-limit, limit);
                        }
                    }
                    self.previous.push_back(done);
                    while self.previous.len() >= DRIFT_SEGMENTS {
                        self.previous.pop_front();
                    }
                }
                self.segment = Some((arrival, (arrival, offset)));
            }
        }
        while self.entries.back().is_some_and(|&(_, o)| o >= offset) {
            self.entries.pop_back();
        }
        self.entries.push_back((arrival, offset));
        while self
            .entries
            .front()
            .is_some_and(|&(at, _)| at < arrival - OFFSET_WINDOW)
            || self.entries.len() > OFFSET_ENTRIES
        {
            self.entries.pop_front();
        }
    }

    /// The estimate [s], once anything was observed.
    pub fn offset(&self) -> Option<f64> {
        self.entries
            .front()
            .map(|&(at, o)| o + self.drift * (self.latest - at))
    }

    /// The drift estimate [s per s]: positive for a vehicle clock that runs slow.
    pub fn drift(&self) -> f64 {
        self.drift
    }

    /// Forgets everything (the vehicle's clock started again).
    pub fn reset(&mut self) {
        *self = Self::default();
    }
}

/// A position message's content, before gating.
#[derive(Debug, Clone, Copy)]
struct Raw {
    time_boot_ms: u32,
    position: [f64; 2],
    velocity: [f64; 2],
    /// GLOBAL_POSITION_INT's hdg, if known [rad].
    hdg: Option<f64>,
}

/// Gated samples that agree with each other, which may be a new track.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    gate: Gate,
    first_ms: u32,
    /// When the first arrived [s, station clock].
    first_arrival: f64,
    last: Raw,
}

/// A clock that jumped forward is followed only if it then runs at the station's rate: its
/// time over a new track's [`REANCHOR_AFTER`] may differ from the arrivals' by this fraction
/// (plus [`CLOCK_AGREE_SLACK`] of arrival jitter).
pub const CLOCK_AGREE: f64 = 0.2;
/// Arrival jitter allowed on top of [`CLOCK_AGREE`] [s].
pub const CLOCK_AGREE_SLACK: f64 = 0.2;

/// The standard-telemetry adapter of one vehicle (module docs).
#[derive(Debug, Clone)]
pub struct StandardTelemetry {
    source: PositionSource,
    home: Home,
    offset: ClockOffset,
    last: Option<StateSample>,
    /// The last ATTITUDE: time_boot_ms, yaw [rad], yawspeed [rad/s] (if finite).
    attitude: Option<(u32, f64, Option<f64>)>,
    candidate: Option<Candidate>,
    /// What was taken and refused.
    pub counters: GateCounters,
}

impl StandardTelemetry {
    /// An adapter reading positions from `source`, global ones about `home`.
    pub fn new(source: PositionSource, home: Home) -> Self {
        Self {
            source,
            home,
            offset: ClockOffset::default(),
            last: None,
            attitude: None,
            candidate: None,
            counters: GateCounters::default(),
        }
    }

    /// Where it reads positions from.
    pub fn source(&self) -> PositionSource {
        self.source
    }

    /// The last sample taken.
    pub fn last(&self) -> Option<&StateSample> {
        self.last.as_ref()
    }

    /// The current clock-offset estimate [s].
    pub fn offset(&self) -> Option<f64> {
        self.offset.offset()
    }

    /// Takes in `msg`, which arrived at `arrival` [s, station clock].
    pub fn push(&mut self, arrival: f64, msg: &MavMessage) -> Intake {
        let raw = match (msg, self.source) {
            (MavMessage::ATTITUDE(a), _) if a.yaw.is_finite() => {
                let rate = f64::from(a.yawspeed);
                self.attitude = Some((
                    a.time_boot_ms,
                    f64::from(a.yaw),
                    rate.is_finite().then_some(rate),
                ));
                return Intake::Nothing;
            }
            (MavMessage::GLOBAL_POSITION_INT(g), PositionSource::Global) => {
                if g.lat == 0 && g.lon == 0 {
                    // No fix yet: not a position at all (and never a new track).
                    self.counters.count(Gate::NoFix);
                    return Intake::Gated(Gate::NoFix);
                }
                let (north, east) = self
                    .home
                    .to_local(f64::from(g.lat) * 1e-7, f64::from(g.lon) * 1e-7);
                Raw {
                    time_boot_ms: g.time_boot_ms,
                    position: [north, east],
                    velocity: [f64::from(g.vx) * 0.01, f64::from(g.vy) * 0.01],
                    hdg: (g.hdg != u16::MAX).then(|| (f64::from(g.hdg) * 0.01).to_radians()),
                }
            }
            (MavMessage::LOCAL_POSITION_NED(l), PositionSource::Local) => Raw {
                time_boot_ms: l.time_boot_ms,
                position: [f64::from(l.x), f64::from(l.y)],
                velocity: [f64::from(l.vx), f64::from(l.vy)],
                hdg: None,
            },
            _ => return Intake::Nothing,
        };
        if !(raw
            .position
            .iter()
            .chain(&raw.velocity)
            .all(|v| v.is_finite()))
        {
            // A NaN is no position; count it with the jumps.
            self.counters.count(Gate::Teleport);
            return Intake::Gated(Gate::Teleport);
        }
        let Some(last) = self.last else {
            let s = self.take(arrival, raw);
            return Intake::Anchored(s, None);
        };
        match self.check(arrival, &last, &raw) {
            None => {
                self.candidate = None;
                Intake::Sample(self.take(arrival, raw))
            }
            Some(gate) => {
                if self.new_track(gate, raw, arrival) {
                    if matches!(gate, Gate::Backwards | Gate::Future) {
                        self.offset.reset();
                    }
                    self.candidate = None;
                    self.counters.reanchored += 1;
                    let s = self.take(arrival, raw);
                    return Intake::Anchored(s, Some(gate));
                }
                self.counters.count(gate);
                Intake::Gated(gate)
            }
        }
    }

    /// The gate `raw` fails against the last sample taken, if any.
    fn check(&self, arrival: f64, last: &StateSample, raw: &Raw) -> Option<Gate> {
        let dt_ms = i64::from(raw.time_boot_ms) - i64::from(last.time_boot_ms);
        if dt_ms == 0 {
            return Some(Gate::Repeat);
        }
        if dt_ms < 0 {
            return Some(Gate::Backwards);
        }
        let offset = self.offset.offset().unwrap_or(arrival);
        if f64::from(raw.time_boot_ms) * 1e-3 + offset - arrival > FUTURE_LIMIT {
            return Some(Gate::Future);
        }
        let dt = dt_ms as f64 * 1e-3;
        let from = Raw {
            time_boot_ms: last.time_boot_ms,
            position: last.position,
            velocity: last.velocity,
            hdg: None,
        };
        let speed = last.velocity[0].hypot(last.velocity[1]);
        if raw.position == last.position
            && raw.velocity == last.velocity
            && speed * dt >= REPEAT_MOTION
        {
            return Some(Gate::Repeat);
        }
        (!consistent(&from, raw)).then_some(Gate::Teleport)
    }

    /// Whether the gated `raw`, arrived at `arrival`, completes a new track (module docs).
    fn new_track(&mut self, gate: Gate, raw: Raw, arrival: f64) -> bool {
        if !matches!(gate, Gate::Backwards | Gate::Teleport | Gate::Future) {
            return false;
        }
        match &mut self.candidate {
            Some(c)
                if c.gate == gate
                    && raw.time_boot_ms > c.last.time_boot_ms
                    && consistent(&c.last, &raw) =>
            {
                c.last = raw;
                let clock = f64::from(raw.time_boot_ms - c.first_ms) * 1e-3;
                let elapsed = arrival - c.first_arrival;
                // A clock ahead must also run as the station's does: one that races or
                // crawls is no clock, whatever it claims.
                let runs_true = gate != Gate::Future
                    || (clock - elapsed).abs() <= CLOCK_AGREE * elapsed + CLOCK_AGREE_SLACK;
                if !runs_true {
                    self.candidate = None;
                    return false;
                }
                clock >= REANCHOR_AFTER
            }
            _ => {
                self.candidate = Some(Candidate {
                    gate,
                    first_ms: raw.time_boot_ms,
                    first_arrival: arrival,
                    last: raw,
                });
                false
            }
        }
    }

    /// Takes `raw` as the newest sample.
    fn take(&mut self, arrival: f64, raw: Raw) -> StateSample {
        let vehicle = f64::from(raw.time_boot_ms) * 1e-3;
        self.offset.observe(arrival, arrival - vehicle);
        let offset = self.offset.offset().unwrap_or(arrival - vehicle);
        let heading = self.heading(&raw);
        let turn_rate = self.turn_rate(&raw, heading);
        let s = StateSample {
            time_boot_ms: raw.time_boot_ms,
            time: (vehicle + offset).min(arrival),
            arrival,
            position: raw.position,
            velocity: raw.velocity,
            heading,
            turn_rate,
        };
        self.counters.accepted += 1;
        self.last = Some(s);
        s
    }

    /// ATTITUDE's yaw of about the same instant, else `hdg`, else the direction of motion,
    /// else the last heading.
    fn heading(&self, raw: &Raw) -> f64 {
        if let Some((t, yaw, _)) = self.attitude {
            if (i64::from(t) - i64::from(raw.time_boot_ms)).abs() <= HEADING_WITHIN_MS {
                return yaw;
            }
        }
        if let Some(h) = raw.hdg {
            return h;
        }
        if raw.velocity[0].hypot(raw.velocity[1]) > 0.1 {
            return raw.velocity[1].atan2(raw.velocity[0]);
        }
        self.last.map_or(0.0, |s| s.heading)
    }
}

impl StandardTelemetry {
    /// The turn rate of a sample of heading `heading` (see [`StateSample::turn_rate`]). A
    /// rover that does not slip turns its velocity at its yaw rate; the quantized velocity
    /// (1 cm/s) is too coarse to measure it from.
    fn turn_rate(&self, raw: &Raw, heading: f64) -> f64 {
        if let Some((t, _, Some(rate))) = self.attitude {
            if (i64::from(t) - i64::from(raw.time_boot_ms)).abs() <= HEADING_WITHIN_MS {
                return rate;
            }
        }
        match self.last {
            Some(last) if raw.time_boot_ms > last.time_boot_ms => {
                let dt = f64::from(raw.time_boot_ms - last.time_boot_ms) * 1e-3;
                let turn = heading - last.heading;
                turn.sin().atan2(turn.cos()) / dt
            }
            _ => 0.0,
        }
    }
}

/// Whether `to` follows from `from` for a rover (the teleport gate's test).
fn consistent(from: &Raw, to: &Raw) -> bool {
    let dt = (f64::from(to.time_boot_ms) - f64::from(from.time_boot_ms)) * 1e-3;
    let dt = dt.max(0.0);
    let mean = [
        0.5 * (from.velocity[0] + to.velocity[0]),
        0.5 * (from.velocity[1] + to.velocity[1]),
    ];
    let miss = (to.position[0] - from.position[0] - mean[0] * dt)
        .hypot(to.position[1] - from.position[1] - mean[1] * dt);
    let dv = (to.velocity[0] - from.velocity[0]).hypot(to.velocity[1] - from.velocity[1]);
    miss <= TELEPORT_SLACK + 0.5 * MAX_ACCEL * dt * dt && dv <= VELOCITY_SLACK + MAX_ACCEL * dt
}

/// A message a vehicle is asked for, at a rate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Wanted {
    /// Its MAVLink message id.
    pub message_id: u32,
    /// Rate [Hz].
    pub rate: f64,
}

/// REQUEST_DATA_STREAM's stream that carries `message_id` on ArduPilot
/// (`GCS_MAVLINK::stream_entries`): POSITION (6) carries GLOBAL_POSITION_INT and
/// LOCAL_POSITION_NED, EXTRA1 (10) ATTITUDE.
#[allow(deprecated)]
pub fn data_stream_of(message_id: u32) -> Option<MavDataStream> {
    match message_id {
        GLOBAL_POSITION_INT_ID | LOCAL_POSITION_NED_ID => {
            Some(MavDataStream::MAV_DATA_STREAM_POSITION)
        }
        ATTITUDE_ID => Some(MavDataStream::MAV_DATA_STREAM_EXTRA1),
        _ => None,
    }
}

/// Where a vehicle's stream requests stand.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StreamPhase {
    /// No heartbeat yet.
    Waiting,
    /// SET_MESSAGE_INTERVAL sent, not every one answered.
    Requesting,
    /// Every SET_MESSAGE_INTERVAL answered.
    Done,
    /// REQUEST_DATA_STREAM instead (UNSUPPORTED or no answer).
    Fallback,
}

/// The message id of `msg` if it is one the stream requests ask for (and measure).
pub fn stream_message_id(msg: &MavMessage) -> Option<u32> {
    match msg {
        MavMessage::GLOBAL_POSITION_INT(_) => Some(GLOBAL_POSITION_INT_ID),
        MavMessage::LOCAL_POSITION_NED(_) => Some(LOCAL_POSITION_NED_ID),
        MavMessage::ATTITUDE(_) => Some(ATTITUDE_ID),
        _ => None,
    }
}

/// A MAVLink message's name, for the messages asked for here (its id otherwise).
pub fn message_name(id: u32) -> String {
    match id {
        GLOBAL_POSITION_INT_ID => "GLOBAL_POSITION_INT".into(),
        LOCAL_POSITION_NED_ID => "LOCAL_POSITION_NED".into(),
        ATTITUDE_ID => "ATTITUDE".into(),
        other => format!("message {other}"),
    }
}

/// How fast one wanted message really arrives from a vehicle.
#[derive(Debug, Clone, Serialize)]
pub struct StreamRate {
    /// Its MAVLink message id.
    pub message_id: u32,
    /// Its name.
    pub message: String,
    /// Received this session.
    pub received: u64,
    /// Over the last [`RATE_WINDOWS`] seconds [Hz].
    pub recent_hz: f64,
    /// From its first to its latest arrival this session [Hz].
    pub mean_hz: Option<f64>,
    #[serde(skip)]
    first: Option<f64>,
    #[serde(skip)]
    last: Option<f64>,
    /// This second's count.
    #[serde(skip)]
    count: u64,
    /// The last whole seconds' counts and lengths.
    #[serde(skip)]
    windows: VecDeque<(u64, f64)>,
}

impl StreamRate {
    fn new(message_id: u32) -> Self {
        Self {
            message_id,
            message: message_name(message_id),
            received: 0,
            recent_hz: 0.0,
            mean_hz: None,
            first: None,
            last: None,
            count: 0,
            windows: VecDeque::new(),
        }
    }

    fn arrived(&mut self, now: f64) {
        self.received += 1;
        self.count += 1;
        let first = *self.first.get_or_insert(now);
        self.last = Some(now);
        if now > first {
            self.mean_hz = Some((self.received - 1) as f64 / (now - first));
        }
    }

    /// Closes a window of `span` seconds.
    fn close(&mut self, span: f64) {
        self.windows.push_back((self.count, span));
        self.count = 0;
        while self.windows.len() > RATE_WINDOWS {
            self.windows.pop_front();
        }
        let (n, t) = self
            .windows
            .iter()
            .fold((0, 0.0), |(n, t), (c, s)| (n + c, t + s));
        self.recent_hz = if t > 0.0 { n as f64 / t } else { 0.0 };
    }

    /// True once a whole [`RATE_WINDOWS`] seconds were measured.
    fn measured(&self) -> bool {
        self.windows.len() >= RATE_WINDOWS
    }

    fn reset(&mut self) {
        *self = Self::new(self.message_id);
    }
}

/// Something the stream requests want logged.
#[derive(Debug, Clone, PartialEq)]
pub enum StreamEvent {
    /// Every message answered: this many ACCEPTED; each message's granted rate [Hz] (None:
    /// refused at every rate).
    Done(u32, Vec<(u32, Option<f64>)>),
    /// SET_MESSAGE_INTERVAL for this message at this rate [Hz] refused with this result; asked
    /// again at the second rate.
    Lowered(u32, f64, f64, &'static str),
    /// SET_MESSAGE_INTERVAL for this message refused with this result down to
    /// [`MIN_STREAM_RATE`]; the next is asked.
    Refused(u32, &'static str),
    /// This message comes at this rate [Hz] against the granted one: asked again.
    Short(u32, f64, f64),
    /// REQUEST_DATA_STREAM instead, and why (`UNSUPPORTED`, `no answer`).
    Fallback(&'static str),
}

/// One vehicle's stream requests.
#[derive(Debug, Clone, Serialize)]
pub struct VehicleStreams {
    /// What it is asked for.
    pub wanted: Vec<Wanted>,
    /// Where it stands.
    pub phase: StreamPhase,
    /// SET_MESSAGE_INTERVALs acknowledged ACCEPTED.
    pub accepted: u32,
    /// COMMAND_LONGs and REQUEST_DATA_STREAMs sent.
    pub sent: u64,
    /// The last result it answered, by name.
    pub last_result: Option<&'static str>,
    /// Retry period [s].
    pub retry: f64,
    /// The rate each wanted message was granted at [Hz], in `wanted`'s order: None until
    /// accepted (or when refused at every rate).
    pub granted: Vec<Option<f64>>,
    /// What each wanted message really arrives at, in `wanted`'s order.
    pub delivered: Vec<StreamRate>,
    /// Times the requests were made again because the messages came too slowly.
    pub rerequests: u32,
    /// The rate now asked for `wanted[next]` [Hz].
    #[serde(skip)]
    asking: f64,
    /// When the requests were last done.
    #[serde(skip)]
    done_at: Option<f64>,
    #[serde(skip)]
    next: usize,
    #[serde(skip)]
    attempts: u32,
    #[serde(skip)]
    answered: bool,
    #[serde(skip)]
    next_try: Option<f64>,
}

impl VehicleStreams {
    fn set_interval(&self, target: u8, w: Wanted, rate: f64, confirmation: u8) -> MavMessage {
        let interval_us = (1e6 / rate).round().clamp(1.0, 1e9) as f32;
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: w.message_id as f32,
            param2: interval_us,
            param3: 0.0,
            param4: 0.0,
            param5: 0.0,
            param6: 0.0,
            param7: 0.0,
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            target_system: target,
            target_component: VEHICLE_COMPONENT_ID,
            confirmation,
        })
    }

    /// REQUEST_DATA_STREAM for every stream that carries a wanted message, at the highest
    /// rate wanted of it [Hz, rounded up].
    #[allow(deprecated)] // REQUEST_DATA_STREAM: what older ArduPilot understands
    fn data_streams(&self, target: u8) -> Vec<MavMessage> {
        let mut streams: Vec<(MavDataStream, f64)> = Vec::new();
        for w in &self.wanted {
            if let Some(s) = data_stream_of(w.message_id) {
                match streams.iter_mut().find(|(id, _)| *id == s) {
                    Some((_, r)) => *r = r.max(w.rate),
                    None => streams.push((s, w.rate)),
                }
            }
        }
        streams
            .into_iter()
            .map(|(id, rate)| {
                MavMessage::REQUEST_DATA_STREAM(REQUEST_DATA_STREAM_DATA {
                    req_message_rate: rate.ceil().clamp(1.0, f64::from(u16::MAX)) as u16,
                    target_system: target,
                    target_component: VEHICLE_COMPONENT_ID,
                    req_stream_id: id,
                    start_stop: 1,
                })
            })
            .collect()
    }

    /// Asks for every wanted message again from the first, at once.
    fn request_again(&mut self, now: f64) {
        self.phase = StreamPhase::Requesting;
        self.next = 0;
        self.attempts = 0;
        self.accepted = 0;
        self.answered = false;
        self.next_try = Some(now);
        self.asking = self.wanted.first().map_or(1.0, |w| w.rate);
    }

    fn fall_back(&mut self, now: f64) {
        self.phase = StreamPhase::Fallback;
        self.attempts = 0;
        self.next_try = Some(now);
    }
}

/// The stream requests of every vehicle that needs them (module docs).
#[derive(Debug, Clone, Default)]
pub struct StreamRequests {
    vehicles: BTreeMap<u8, VehicleStreams>,
    events: Vec<(f64, u8, StreamEvent)>,
}

impl StreamRequests {
    /// No vehicle yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Vehicle `id`, whose link delays commands by `delay` [s], is to be asked for `wanted`
    /// once it is heard ([`StreamRequests::start`]).
    pub fn add(&mut self, id: u8, delay: f64, wanted: Vec<Wanted>) {
        self.vehicles.insert(
            id,
            VehicleStreams {
                granted: vec![None; wanted.len()],
                delivered: wanted
                    .iter()
                    .map(|w| StreamRate::new(w.message_id))
                    .collect(),
                rerequests: 0,
                asking: wanted.first().map_or(1.0, |w| w.rate),
                done_at: None,
                wanted,
                phase: StreamPhase::Waiting,
                accepted: 0,
                sent: 0,
                last_result: None,
                retry: retry_period(delay),
                next: 0,
                attempts: 0,
                answered: false,
                next_try: None,
            },
        );
    }

    /// Every vehicle's requests.
    pub fn vehicles(&self) -> &BTreeMap<u8, VehicleStreams> {
        &self.vehicles
    }

    /// Vehicle `id` was heard at `now`: the first time (or after a restart, with `again`) its
    /// requests begin.
    pub fn start(&mut self, now: f64, id: u8, again: bool) {
        if let Some(v) = self.vehicles.get_mut(&id) {
            if v.phase == StreamPhase::Waiting || again {
                v.request_again(now);
                v.granted = vec![None; v.wanted.len()];
                v.done_at = None;
                if again {
                    // A restarted vehicle: its streams begin again, and so does their measure.
                    v.rerequests = 0;
                    v.delivered.iter_mut().for_each(StreamRate::reset);
                }
            }
        }
    }

    /// A message `message_id` from `id` arrived at `now`: counted for its delivered rate.
    pub fn on_message(&mut self, now: f64, id: u8, message_id: u32) {
        if let Some(v) = self.vehicles.get_mut(&id) {
            for r in v
                .delivered
                .iter_mut()
                .filter(|r| r.message_id == message_id)
            {
                r.arrived(now);
            }
        }
    }

    /// Closes a window of `span` seconds of every delivered rate (once a second), and asks
    /// again a vehicle whose granted streams come at less than half their rate.
    pub fn close_window(&mut self, now: f64, span: f64) {
        for (&id, v) in &mut self.vehicles {
            for r in &mut v.delivered {
                r.close(span);
            }
            if v.phase != StreamPhase::Done
                || v.rerequests >= REREQUESTS
                || v.done_at.is_none_or(|d| now - d < RATE_WINDOWS as f64)
            {
                continue;
            }
            let short = v
                .granted
                .iter()
                .zip(&v.delivered)
                .find(|(g, r)| r.measured() && g.is_some_and(|g| r.recent_hz < 0.5 * g));
            if let Some((g, r)) = short {
                self.events.push((
                    now,
                    id,
                    StreamEvent::Short(r.message_id, r.recent_hz, g.unwrap_or(0.0)),
                ));
                v.rerequests += 1;
                v.request_again(now);
                for r in &mut v.delivered {
                    r.windows.clear();
                }
            }
        }
    }

    /// A COMMAND_ACK from `id`, addressed to us.
    pub fn on_ack(&mut self, now: f64, id: u8, command: MavCmd, result: MavResult) {
        let Some(v) = self.vehicles.get_mut(&id) else {
            return;
        };
        if command != MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
            || v.phase != StreamPhase::Requesting
            || matches!(
                result,
                MavResult::MAV_RESULT_IN_PROGRESS | MavResult::MAV_RESULT_TEMPORARILY_REJECTED
            )
        {
            return;
        }
        v.answered = true;
        v.last_result = Some(result_name(result));
        let msg = v.wanted[v.next].message_id;
        match result {
            MavResult::MAV_RESULT_ACCEPTED => {
                v.accepted += 1;
                v.granted[v.next] = Some(v.asking);
            }
            MavResult::MAV_RESULT_UNSUPPORTED => {
                v.fall_back(now);
                self.events
                    .push((now, id, StreamEvent::Fallback("UNSUPPORTED")));
                return;
            }
            other if v.asking / 2.0 >= MIN_STREAM_RATE => {
                // Too fast for it: the same message again, at half the rate.
                let lower = v.asking / 2.0;
                self.events.push((
                    now,
                    id,
                    StreamEvent::Lowered(msg, v.asking, lower, result_name(other)),
                ));
                v.asking = lower;
                v.attempts = 0;
                v.next_try = Some(now);
                return;
            }
            other => {
                self.events
                    .push((now, id, StreamEvent::Refused(msg, result_name(other))));
            }
        }
        v.next += 1;
        v.attempts = 0;
        if v.next >= v.wanted.len() {
            v.phase = StreamPhase::Done;
            v.next_try = None;
            v.done_at = Some(now);
            let granted = v
                .wanted
                .iter()
                .zip(&v.granted)
                .map(|(w, g)| (w.message_id, *g))
                .collect();
            self.events
                .push((now, id, StreamEvent::Done(v.accepted, granted)));
        } else {
            v.asking = v.wanted[v.next].rate;
            v.next_try = Some(now);
        }
    }

    /// Station time of the next request due.
    pub fn next_deadline(&self) -> f64 {
        earliest(self.vehicles.values().filter_map(|v| v.next_try))
    }

    /// The requests due at `now`, as (target system id, message).
    pub fn poll(&mut self, now: f64) -> Vec<(u8, MavMessage)> {
        let mut out = Vec::new();
        for (&id, v) in &mut self.vehicles {
            if !due(&mut v.next_try, now, v.retry) {
                continue;
            }
            match v.phase {
                StreamPhase::Requesting => {
                    if v.attempts == NO_ANSWER_AFTER && !v.answered {
                        v.fall_back(now);
                        self.events
                            .push((now, id, StreamEvent::Fallback("no answer")));
                    } else {
                        let confirmation = count_try(&mut v.attempts);
                        let m = v.set_interval(id, v.wanted[v.next], v.asking, confirmation);
                        out.push((id, m));
                        v.sent += 1;
                        continue;
                    }
                }
                StreamPhase::Fallback => {}
                StreamPhase::Waiting | StreamPhase::Done => {
                    v.next_try = None;
                    continue;
                }
            }
            // Fallback: REQUEST_DATA_STREAM, a bounded number of times.
            if v.attempts >= FALLBACK_SENDS {
                v.next_try = None;
                continue;
            }
            v.attempts += 1;
            for m in v.data_streams(id) {
                out.push((id, m));
                v.sent += 1;
            }
            v.next_try = (v.attempts < FALLBACK_SENDS).then_some(now + v.retry);
        }
        out
    }

    /// Events since the last call: (station time, system id, event).
    pub fn take_events(&mut self) -> Vec<(f64, u8, StreamEvent)> {
        std::mem::take(&mut self.events)
    }
}

#[cfg(test)]
#[allow(deprecated)] // REQUEST_DATA_STREAM
mod tests {
    use super::*;
    use proto::dialect::{ATTITUDE_DATA, GLOBAL_POSITION_INT_DATA, LOCAL_POSITION_NED_DATA};
    use proto::rover::{global_position_int, Kinematics};

    fn global(ms: u32, p: [f64; 2], v: [f64; 2]) -> MavMessage {
        global_position_int(
            &Home::SITL,
            &Kinematics {
                time_boot_ms: ms,
                position: p,
                velocity: v,
                heading: 0.3,
            },
        )
    }

    fn want(message_id: u32, rate: f64) -> Wanted {
        Wanted { message_id, rate }
    }

    /// An answer of `id` at `t` to its SET_MESSAGE_INTERVAL.
    fn interval_ack(r: &mut StreamRequests, t: f64, id: u8, result: MavResult) {
        r.on_ack(t, id, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, result)
    }

    fn local(ms: u32, p: [f64; 2], v: [f64; 2]) -> MavMessage {
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: ms,
            x: p[0] as f32,
            y: p[1] as f32,
            z: 0.0,
            vx: v[0] as f32,
            vy: v[1] as f32,
            vz: 0.0,
        })
    }

    fn sample(i: Intake) -> StateSample {
        match i {
            Intake::Sample(s) | Intake::Anchored(s, _) => s,
            other => panic!("not taken: {other:?}"),
        }
    }

    #[test]
    fn the_turn_rate_is_attitudes_yawspeed_else_the_change_of_heading() {
        let mut a = StandardTelemetry::new(PositionSource::Global, Home::SITL);
        let at = |ms: u32, heading: f64| {
            global_position_int(
                &Home::SITL,
                &Kinematics {
                    time_boot_ms: ms,
                    position: [0.2 * f64::from(ms - 1000) * 1e-3, 0.0],
                    velocity: [0.2, 0.0],
                    heading,
                },
            )
        };
        let s = sample(a.push(5.0, &at(1000, 0.0)));
        assert_eq!(s.turn_rate, 0.0, "nothing to measure it from yet");
        // hdg alone (0.01 deg): the change of heading over the time between the samples.
        let s = sample(a.push(5.1, &at(1100, 0.02)));
        assert!((s.turn_rate - 0.2).abs() < 3e-3, "{}", s.turn_rate);
        a.push(
            5.15,
            &MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: 1200,
                yaw: 0.04,
                yawspeed: 0.2,
                ..ATTITUDE_DATA::default()
            }),
        );
        let s = sample(a.push(5.2, &at(1200, 0.04)));
        assert!(
            (s.turn_rate - 0.2).abs() < 1e-6,
            "yawspeed: {}",
            s.turn_rate
        );
        assert!((s.telemetry().turn_rate - 0.2).abs() < 1e-6);
    }

    #[test]
    fn global_positions_map_about_home_with_heading_from_attitude_or_hdg() {
        let mut a = StandardTelemetry::new(PositionSource::Global, Home::SITL);
        let s = sample(a.push(5.0, &global(1000, [3.0, -4.0], [0.5, 0.25])));
        assert!((s.position[0] - 3.0).abs() < 0.02 && (s.position[1] + 4.0).abs() < 0.02);
        assert_eq!(s.velocity, [0.5, 0.25]);
        assert!((s.heading - 0.3).abs() < 1e-3, "hdg: {}", s.heading);
        a.push(
            5.05,
            &MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: 1050,
                yaw: -1.0,
                ..ATTITUDE_DATA::default()
            }),
        );
        let s = sample(a.push(5.1, &global(1100, [3.05, -3.975], [0.5, 0.25])));
        assert_eq!(s.heading, -1.0, "ATTITUDE of the same instant");
        // A local position is not read from a global adapter, and vice versa.
        assert_eq!(
            a.push(5.2, &local(1200, [0.0; 2], [0.0; 2])),
            Intake::Nothing
        );
        let mut l = StandardTelemetry::new(PositionSource::Local, Home::SITL);
        assert_eq!(
            l.push(5.0, &global(1000, [0.0; 2], [0.0; 2])),
            Intake::Nothing
        );
        let s = sample(l.push(5.0, &local(1000, [1.0, 2.0], [0.0, 0.0])));
        assert_eq!(s.position, [1.0, 2.0]);
        let (lat, lon) = Home::SITL.to_geodetic(0.0, 0.0);
        let g = GLOBAL_POSITION_INT_DATA {
            hdg: u16::MAX,
            time_boot_ms: 1,
            lat: (lat * 1e7).round() as i32,
            lon: (lon * 1e7).round() as i32,
            ..GLOBAL_POSITION_INT_DATA::default()
        };
        let mut a = StandardTelemetry::new(PositionSource::Global, Home::SITL);
        let s = sample(a.push(0.0, &MavMessage::GLOBAL_POSITION_INT(g.clone())));
        assert_eq!(s.heading, 0.0, "unknown hdg, standing still");
        // Latitude and longitude 0: ArduPilot's "no position yet", not a position.
        let none = GLOBAL_POSITION_INT_DATA {
            lat: 0,
            lon: 0,
            time_boot_ms: 2,
            ..g
        };
        assert_eq!(
            a.push(0.1, &MavMessage::GLOBAL_POSITION_INT(none)),
            Intake::Gated(Gate::NoFix)
        );
        assert_eq!(a.counters.no_fix, 1);
    }

    #[test]
    fn the_offset_is_the_fastest_delivery_and_follows_a_drift() {
        let mut a = StandardTelemetry::new(PositionSource::Local, Home::SITL);
        // 10 Hz, vehicle clock 100 s behind, latency 20 ms plus 0-50 ms of jitter.
        let mut ages = Vec::new();
        for k in 0..200u32 {
            let jitter = f64::from((k * 37) % 51) * 1e-3;
            let t = f64::from(k) * 0.1;
            let arrival = 100.0 + t + 0.020 + jitter;
            let s = sample(a.push(arrival, &local(k * 100, [0.0; 2], [0.0; 2])));
            assert!(s.age() >= 0.0);
            if k > 60 {
                // The sample's measured age is its jitter above the fastest seen.
                ages.push((s.age() - jitter).abs());
            }
        }
        assert!(ages.iter().all(|e| *e < 1.5e-3), "{ages:?}");
        // The vehicle's clock runs 1000 ppm slow from now on: the window follows it.
        let mut a = StandardTelemetry::new(PositionSource::Local, Home::SITL);
        let mut last = 0.0;
        for k in 0..600u32 {
            let t = f64::from(k) * 0.1;
            let arrival = t + 0.010 + f64::from((k * 13) % 41) * 1e-3;
            let vehicle_ms = (t * (1.0 - 1e-3) * 1000.0).round() as u32;
            let s = sample(a.push(arrival, &local(vehicle_ms, [0.0; 2], [0.0; 2])));
            last = s.time - t;
        }
        // Without the window the minimum would still be the start's; with it, the sample
        // time is within the window's drift (10 ms) and the jitter grid of the truth + 10 ms.
        assert!((last - 0.010).abs() < 0.012, "{last}");
    }

    #[test]
    fn a_vehicle_clock_one_percent_slow_is_followed_along_its_drift() {
        // PX4's SIH under load: its clock 1 % slow, 50 Hz, latency 5 ms plus 0-20 ms jitter.
        // A sample's station time should be when it would have come at the fastest latency.
        let mut c = ClockOffset::default();
        let mut worst: f64 = 0.0;
        for k in 0..3000u32 {
            let t = f64::from(k) * 0.02;
            let vehicle = t * 0.99;
            let jitter = f64::from((k * 37) % 21) * 1e-3;
            let arrival = 3.0 + t + 0.005 + jitter;
            c.observe(arrival, arrival - vehicle);
            if t > 2.0 * OFFSET_WINDOW {
                let dated = vehicle + c.offset().unwrap();
                worst = worst.max((dated - (3.005 + t)).abs());
            }
        }
        assert!((c.drift() - 0.01).abs() < 1e-3, "{}", c.drift());
        assert!(worst < 0.004, "{worst}");
        // Without jitter the estimate is the offset now, not the window's oldest (which is
        // 10 s x 1 % = 0.1 s behind).
        let mut d = ClockOffset::default();
        for k in 0..3000u32 {
            let t = f64::from(k) * 0.02;
            d.observe(3.0 + t, 3.0 + t - t * 0.99);
        }
        assert!(
            (d.offset().unwrap() - (3.0 + 59.98 * 0.01)).abs() < 2e-3,
            "{:?}",
            d.offset()
        );
    }

    #[test]
    fn each_gate_refuses_and_counts_and_a_glitch_does_not_move_the_track() {
        let mut a = StandardTelemetry::new(PositionSource::Local, Home::SITL);
        let v = [1.0, 0.0];
        let mut ms = 0;
        let push = |a: &mut StandardTelemetry, ms: u32, x: f64, v: [f64; 2]| {
            a.push(f64::from(ms) * 1e-3, &local(ms, [x, 0.0], v))
        };
        for _ in 0..10 {
            sample(push(&mut a, ms, f64::from(ms) * 1e-3, v));
            ms += 100;
        }
        // Teleport: 50 m off for one sample.
        assert_eq!(push(&mut a, ms, 50.0, v), Intake::Gated(Gate::Teleport));
        // Repeat: the same time again.
        assert_eq!(push(&mut a, ms - 100, 0.9, v), Intake::Gated(Gate::Repeat));
        // Backwards.
        assert_eq!(
            push(&mut a, ms - 300, 0.7, v),
            Intake::Gated(Gate::Backwards)
        );
        // Frozen: moving at 1 m/s, position and velocity unchanged 0.1 s later.
        assert_eq!(push(&mut a, ms, 0.9, v), Intake::Gated(Gate::Repeat));
        // Far future: 5 s ahead of its arrival.
        assert_eq!(
            a.push(f64::from(ms) * 1e-3, &local(ms + 5000, [1.0, 0.0], v)),
            Intake::Gated(Gate::Future)
        );
        // The track goes on where it was.
        let s = sample(push(&mut a, ms, 1.0, v));
        assert_eq!(s.position, [1.0, 0.0]);
        // A stopped rover repeating its position is not a repeat.
        sample(push(&mut a, ms + 100, 1.1, [0.0; 2]));
        sample(push(&mut a, ms + 200, 1.1, [0.0; 2]));
        let c = a.counters;
        assert_eq!(
            (
                c.accepted,
                c.teleport,
                c.repeat,
                c.backwards,
                c.future,
                c.reanchored
            ),
            (13, 1, 2, 1, 1, 0)
        );
    }

    /// Pushes `sample(k)` (arrival, message) for each `k` of `ks`, every one refused by `gate`
    /// until the first that starts a new track after it: that `k` and its sample.
    fn first_anchor(
        a: &mut StandardTelemetry,
        ks: std::ops::Range<u32>,
        gate: Gate,
        sample: impl Fn(u32) -> (f64, MavMessage),
    ) -> Option<(u32, StateSample)> {
        for k in ks {
            let (now, msg) = sample(k);
            match a.push(now, &msg) {
                Intake::Gated(g) if g == gate => {}
                Intake::Anchored(s, Some(g)) if g == gate => return Some((k, s)),
                other => panic!("{k}: {other:?}"),
            }
        }
        None
    }

    #[test]
    fn gated_samples_that_agree_for_a_second_are_a_new_track_and_a_clock_ahead_only_if_it_runs_true(
    ) {
        // A restart: the clock starts again from 0 at the same place.
        let mut a = StandardTelemetry::new(PositionSource::Local, Home::SITL);
        for k in 0..50u32 {
            sample(a.push(
                f64::from(k) * 0.1,
                &local(60_000 + k * 100, [2.0, 0.0], [0.0; 2]),
            ));
        }
        let (k, s) = first_anchor(&mut a, 0..20, Gate::Backwards, |k| {
            (
                5.0 + f64::from(k) * 0.1,
                local(k * 100, [2.0, 0.0], [0.0; 2]),
            )
        })
        .expect("a restart is taken as one");
        assert_eq!(k, 10, "after a second of its new clock");
        assert!(
            s.age().abs() < 1e-9,
            "the offset started again: {}",
            s.age()
        );
        // A position reset: 30 m away, and staying there.
        let mut a = StandardTelemetry::new(PositionSource::Local, Home::SITL);
        sample(a.push(0.0, &local(0, [0.0; 2], [0.0; 2])));
        let gated = (1..=11u32)
            .filter(|k| {
                matches!(
                    a.push(f64::from(*k) * 0.1, &local(k * 100, [30.0, 0.0], [0.0; 2])),
                    Intake::Gated(Gate::Teleport)
                )
            })
            .count();
        assert_eq!((gated, a.counters.reanchored), (10, 1));
        // A clock that steps 100 s forward and then runs as the station's: a new track after
        // a second of it, its samples then taken as fresh.
        let mut a = StandardTelemetry::new(PositionSource::Local, Home::SITL);
        sample(a.push(0.0, &local(0, [0.0; 2], [0.0; 2])));
        let (k, s) = first_anchor(&mut a, 1..30, Gate::Future, |k| {
            (
                f64::from(k) * 0.1,
                local(100_000 + k * 100, [0.0; 2], [0.0; 2]),
            )
        })
        .expect("a clock step forward is followed");
        assert_eq!(k, 11, "after a second of the new clock");
        assert!(
            s.age().abs() < 1e-9,
            "the offset started again: {}",
            s.age()
        );
        let next = a.push(3.0, &local(100_000 + 30 * 100, [0.0; 2], [0.0; 2]));
        assert!(matches!(next, Intake::Sample(_)), "{next:?}");
        // A clock 10 s ahead that runs twice as fast as the station's is refused as long as
        // it stays so.
        let mut a = StandardTelemetry::new(PositionSource::Local, Home::SITL);
        sample(a.push(0.0, &local(0, [0.0; 2], [0.0; 2])));
        for k in 1..100u32 {
            let now = f64::from(k) * 0.1;
            assert_eq!(
                a.push(now, &local(10_000 + k * 200, [0.0; 2], [0.0; 2])),
                Intake::Gated(Gate::Future)
            );
        }
    }

    #[test]
    fn streams_are_requested_one_at_a_time_and_fall_back_without_an_answer() {
        let wanted = vec![want(GLOBAL_POSITION_INT_ID, 50.0), want(ATTITUDE_ID, 10.0)];
        let mut r = StreamRequests::new();
        r.add(1, 0.0, wanted.clone());
        r.add(2, 0.4, wanted);
        assert!(r.poll(0.0).is_empty(), "nothing before a heartbeat");
        r.start(0.0, 1, false);
        r.start(0.0, 2, false);
        let out = r.poll(0.0);
        let params = |m: &MavMessage| match m {
            MavMessage::COMMAND_LONG(c) => {
                assert_eq!(c.command, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL);
                (c.param1, c.param2, c.confirmation)
            }
            other => panic!("{other:?}"),
        };
        assert_eq!(out.len(), 2);
        assert_eq!(params(&out[0].1), (33.0, 20_000.0, 0));
        // Vehicle 1 accepts: the next message is asked at once.
        interval_ack(&mut r, 0.01, 1, MavResult::MAV_RESULT_ACCEPTED);
        let out = r.poll(0.01);
        assert_eq!(out.len(), 1);
        assert_eq!(params(&out[0].1), (30.0, 100_000.0, 0));
        interval_ack(&mut r, 0.02, 1, MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(r.vehicles()[&1].phase, StreamPhase::Done);
        // Vehicle 2 never answers: five tries at 0.5 + 2 x 0.4 s, then REQUEST_DATA_STREAM
        // for POSITION and EXTRA1, three times.
        let mut t = 0.0;
        let mut sets = 1;
        let mut fallbacks = Vec::new();
        while t < 20.0 {
            t += 0.1;
            for (id, m) in r.poll(t) {
                assert_eq!(id, 2);
                match m {
                    MavMessage::COMMAND_LONG(_) => sets += 1,
                    MavMessage::REQUEST_DATA_STREAM(d) => {
                        fallbacks.push((d.req_stream_id, d.req_message_rate, d.start_stop))
                    }
                    other => panic!("{other:?}"),
                }
            }
        }
        assert_eq!(sets, 5);
        assert_eq!(
            fallbacks,
            [
                (MavDataStream::MAV_DATA_STREAM_POSITION, 50, 1),
                (MavDataStream::MAV_DATA_STREAM_EXTRA1, 10, 1)
            ]
            .repeat(3)
        );
        assert_eq!(r.vehicles()[&2].phase, StreamPhase::Fallback);
        let events = r.take_events();
        assert!(events.contains(&(
            0.02,
            1,
            StreamEvent::Done(2, vec![(33, Some(50.0)), (30, Some(10.0))])
        )));
        assert!(events
            .iter()
            .any(|e| e.1 == 2 && e.2 == StreamEvent::Fallback("no answer")));
        // UNSUPPORTED falls back at once.
        let mut r = StreamRequests::new();
        r.add(3, 0.0, vec![want(LOCAL_POSITION_NED_ID, 20.0)]);
        r.start(0.0, 3, false);
        r.poll(0.0);
        interval_ack(&mut r, 0.01, 3, MavResult::MAV_RESULT_UNSUPPORTED);
        let out = r.poll(0.01);
        assert!(
            matches!(&out[..], [(3, MavMessage::REQUEST_DATA_STREAM(d))] if d.req_stream_id == MavDataStream::MAV_DATA_STREAM_POSITION && d.req_message_rate == 20),
            "{out:?}"
        );
    }

    #[test]
    fn a_rate_refused_as_too_fast_is_asked_again_at_half_until_accepted() {
        let mut r = StreamRequests::new();
        r.add(
            2,
            0.0,
            vec![want(GLOBAL_POSITION_INT_ID, 50.0), want(ATTITUDE_ID, 10.0)],
        );
        r.start(0.0, 2, false);
        let interval = |out: &[(u8, MavMessage)]| match out {
            [(2, MavMessage::COMMAND_LONG(c))] => (c.param1, c.param2),
            other => panic!("{other:?}"),
        };
        use MavResult::{MAV_RESULT_ACCEPTED as OK, MAV_RESULT_DENIED as DENIED};
        // ArduPilot Rover at its 50 Hz loop: 20 ms is too fast, 40 ms is taken.
        assert_eq!(interval(&r.poll(0.0)), (33.0, 20_000.0));
        interval_ack(&mut r, 0.1, 2, DENIED);
        assert_eq!(interval(&r.poll(0.1)), (33.0, 40_000.0));
        interval_ack(&mut r, 0.2, 2, OK);
        assert_eq!(interval(&r.poll(0.2)), (30.0, 100_000.0));
        interval_ack(&mut r, 0.3, 2, OK);
        let v = &r.vehicles()[&2];
        assert_eq!(v.phase, StreamPhase::Done);
        assert_eq!(v.granted, vec![Some(25.0), Some(10.0)]);
        assert_eq!(
            r.take_events(),
            vec![
                (0.1, 2, StreamEvent::Lowered(33, 50.0, 25.0, "DENIED")),
                (
                    0.3,
                    2,
                    StreamEvent::Done(2, vec![(33, Some(25.0)), (30, Some(10.0))])
                )
            ]
        );
        // A vehicle that refuses every rate: 50, 25, 12.5, 6.25, 3.125, 1.5625 Hz, then the
        // message is left at its own rate.
        let mut r = StreamRequests::new();
        r.add(3, 0.0, vec![want(GLOBAL_POSITION_INT_ID, 50.0)]);
        r.start(0.0, 3, false);
        let mut asked = Vec::new();
        let mut t = 0.0;
        while r.vehicles()[&3].phase == StreamPhase::Requesting {
            for (_, m) in r.poll(t) {
                if let MavMessage::COMMAND_LONG(c) = m {
                    asked.push(1e6 / f64::from(c.param2));
                }
            }
            interval_ack(&mut r, t, 3, DENIED);
            t += 0.1;
        }
        assert_eq!(asked, vec![50.0, 25.0, 12.5, 6.25, 3.125, 1.5625]);
        assert_eq!(r.vehicles()[&3].granted, vec![None]);
        assert!(r
            .take_events()
            .contains(&(0.5, 3, StreamEvent::Refused(33, "DENIED"))));
    }

    #[test]
    fn the_delivered_rate_is_measured_and_a_short_stream_asked_again() {
        let mut r = StreamRequests::new();
        r.add(2, 0.0, vec![want(GLOBAL_POSITION_INT_ID, 25.0)]);
        r.start(0.0, 2, false);
        r.poll(0.0);
        interval_ack(&mut r, 0.0, 2, MavResult::MAV_RESULT_ACCEPTED);
        r.take_events();
        // 25 Hz for 6 s: measured as such, nothing asked again.
        let mut t = 0.0;
        for second in 1..=6 {
            while t < f64::from(second) - 1e-9 {
                r.on_message(t, 2, GLOBAL_POSITION_INT_ID);
                r.on_message(t, 2, ATTITUDE_ID); // not wanted: not counted
                t += 0.04;
            }
            r.close_window(f64::from(second), 1.0);
        }
        let d = &r.vehicles()[&2].delivered[0];
        assert_eq!(d.message, "GLOBAL_POSITION_INT");
        assert!((d.recent_hz - 25.0).abs() < 0.5, "{d:?}");
        assert!((d.mean_hz.unwrap() - 25.0).abs() < 0.1, "{d:?}");
        assert!(r.take_events().is_empty());
        assert!(r.poll(6.0).is_empty());
        // Then 1 Hz (the firmware's default again): once the last five seconds average
        // below half the granted rate, asked again.
        for second in 7..=11 {
            r.on_message(f64::from(second) - 0.5, 2, GLOBAL_POSITION_INT_ID);
            r.close_window(f64::from(second), 1.0);
        }
        let events = r.take_events();
        assert!(
            matches!(&events[..], [(9.0, 2, StreamEvent::Short(33, got, granted))] if *got < 12.5 && *granted == 25.0),
            "{events:?}"
        );
        assert_eq!(r.vehicles()[&2].rerequests, 1);
        assert!(
            matches!(&r.poll(11.0)[..], [(2, MavMessage::COMMAND_LONG(c))] if c.param2 == 40_000.0)
        );
    }

    #[test]
    fn only_predictors_of_states_alone_run_an_external_leader() {
        use crate::PredictorKind as K;
        for k in [K::None, K::Kinematic, K::RobustKinematic] {
            assert!(crate::config::check_predictor(k).is_ok());
        }
        for k in [K::Standard, K::Robust] {
            let m = crate::config::check_predictor(k).unwrap_err();
            assert!(m.contains(k.name()) && m.contains("kinematic, robust-kinematic or none"));
        }
    }
}
