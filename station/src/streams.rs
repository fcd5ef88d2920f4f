//! Stream requests: every vehicle on standard telemetry is asked for the messages it needs at
//! the rate it needs, and what arrives is measured.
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
//! Time: `now` is seconds on the ground station's clock. Nothing here reads a clock.

use crate::commander::{count_try, due, earliest, result_name, retry_period, NO_ANSWER_AFTER};
use crate::schema::{ATTITUDE_ID, GLOBAL_POSITION_INT_ID, LOCAL_POSITION_NED_ID};
use proto::contract::VEHICLE_COMPONENT_ID;
#[allow(deprecated)] // REQUEST_DATA_STREAM: what older ArduPilot understands
use proto::dialect::{
    MavCmd, MavDataStream, MavResult, COMMAND_LONG_DATA, REQUEST_DATA_STREAM_DATA,
};
use proto::MavMessage;
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};

/// How often REQUEST_DATA_STREAM is sent, having no acknowledgement.
pub const FALLBACK_SENDS: u32 = 3;
/// The lowest rate a refused SET_MESSAGE_INTERVAL is asked again at [Hz]: below it the
/// message is left at the vehicle's own rate.
pub const MIN_STREAM_RATE: f64 = 1.0;
/// Seconds (one-second windows) over which a stream's delivered rate is measured.
pub const RATE_WINDOWS: usize = 5;
/// How often a vehicle whose streams come at less than half the rate granted is asked again.
pub const REREQUESTS: u32 = 3;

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

    fn want(message_id: u32, rate: f64) -> Wanted {
        Wanted { message_id, rate }
    }

    /// An answer of `id` at `t` to its SET_MESSAGE_INTERVAL.
    fn interval_ack(r: &mut StreamRequests, t: f64, id: u8, result: MavResult) {
        r.on_ack(t, id, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, result)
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
}
