//! Vehicles that are not ours, as a pure core: an external leader (any MAVLink vehicle, driven
//! by a person or by its own autopilot) and stock followers (ArduPilot Rover, PX4) report only
//! the standard messages, not the four of our contract. [`StandardTelemetry`] turns them into
//! state samples the ground station can predict from ([`crate::streams`] asks each vehicle for
//! the messages it needs at the rate it needs).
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
//! Time: `now`/`arrival` are seconds on the ground station's clock. Nothing here reads a clock.

use crate::schema::PositionSource;
use proto::contract::VehicleTelemetry;
use proto::rover::Home;
use proto::MavMessage;
use serde::Serialize;
use std::collections::VecDeque;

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
