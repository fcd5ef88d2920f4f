//! A leader that is not ours, for the network world: a rover on a circle that publishes only
//! HEARTBEAT, GLOBAL_POSITION_INT and ATTITUDE (10 Hz, jittered), answers stream requests as
//! configured, and sends the bad samples it is told to ([`ForeignLeaderConfig`]).

use proto::frame::FrameParser;
use rand_xoshiro::rand_core::{Rng, SeedableRng};
use rand_xoshiro::SplitMix64;

/// How a [`ForeignLeader`] answers stream requests.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StreamAnswer {
    /// Answers nothing and keeps its rate (a script that publishes at a fixed rate).
    #[default]
    Ignore,
    /// Acknowledges SET_MESSAGE_INTERVAL ACCEPTED and publishes at the rate asked.
    Accept,
    /// Answers SET_MESSAGE_INTERVAL UNSUPPORTED (older ArduPilot) and takes
    /// REQUEST_DATA_STREAM's rate.
    Unsupported,
}

/// A bad sample a [`ForeignLeader`] sends, at times of its own clock [s].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SampleFault {
    /// The sample taken at or after `at` is displaced by `by` [m] (one sample).
    Teleport {
        /// When.
        at: f64,
        /// How far [m].
        by: [f64; 2],
    },
    /// Nothing is sent during `[from, to)`.
    Stop {
        /// From.
        from: f64,
        /// To.
        to: f64,
    },
    /// During `[from, to)` the sample taken at `from` is sent again and again.
    Repeat {
        /// From.
        from: f64,
        /// To.
        to: f64,
    },
    /// The sample taken at or after `at` carries a time `by` earlier [s] (one sample).
    Backwards {
        /// When.
        at: f64,
        /// How much earlier [s].
        by: f64,
    },
    /// During `[from, to)` the samples carry a time `by` later [s].
    Future {
        /// From.
        from: f64,
        /// To.
        to: f64,
        /// How much later [s].
        by: f64,
    },
}

/// A leader that is not ours, as a pymavlink script on a rover would be: it publishes only
/// HEARTBEAT (1 Hz), GLOBAL_POSITION_INT and ATTITUDE (at `rate`, each sample sent 0 to
/// `jitter` seconds after it was taken, deterministic pseudo-random), driving the circle
/// `p(tau) = (R sin(w tau), R (1 - cos(w tau)))` from `start` on (at rest at the origin
/// before), positions about the scenario's home. It obeys no command.
#[derive(Debug, Clone, PartialEq)]
pub struct ForeignLeaderConfig {
    /// Circle radius R [m].
    pub radius: f64,
    /// Angular rate w [rad/s].
    pub turn_rate: f64,
    /// Its clock time when it starts driving [s].
    pub start: f64,
    /// Samples per second [Hz] (default 10).
    pub rate: f64,
    /// Largest delay of a sample's sending after it was taken [s] (default 0.05).
    pub jitter: f64,
    /// Seed of the jitter.
    pub seed: u64,
    /// Its clock at the world's start [ms] (it booted long before).
    pub boot_ms: u32,
    /// How it answers stream requests.
    pub answer: StreamAnswer,
    /// Bad samples it sends.
    pub faults: Vec<SampleFault>,
}

impl Default for ForeignLeaderConfig {
    /// The paper's circle (R = 1 m, w = 0.2 rad/s), started 0.5 s in, 10 Hz, 0-50 ms jitter.
    fn default() -> Self {
        Self {
            radius: 1.0,
            turn_rate: 0.2,
            start: 0.5,
            rate: 10.0,
            jitter: 0.05,
            seed: 1,
            boot_ms: 123_456,
            answer: StreamAnswer::Ignore,
            faults: Vec::new(),
        }
    }
}

/// What a [`ForeignLeader`] received.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ForeignCounters {
    /// Frames it parsed.
    pub frames: u64,
    /// COMMAND_LONGs other than stream requests (mode, arming: it must get none).
    pub commands: u64,
    /// SET_MESSAGE_INTERVAL commands.
    pub set_interval: u64,
    /// REQUEST_DATA_STREAMs.
    pub data_streams: u64,
    /// Setpoints (SET_POSITION_TARGET_*: it must get none).
    pub setpoints: u64,
    /// Samples it sent.
    pub samples: u64,
}

/// The foreign leader's node (see [`ForeignLeaderConfig`]).
#[derive(Debug)]
pub struct ForeignLeader {
    cfg: ForeignLeaderConfig,
    system_id: u8,
    home: proto::rover::Home,
    interval: f64,
    /// Index of the next sample and its time [s, own clock since the world's start].
    next_sample: u64,
    next_sample_at: f64,
    /// Samples taken, waiting for their sending time (time due [s], frames).
    queued: std::collections::VecDeque<(f64, Vec<Vec<u8>>)>,
    next_heartbeat: f64,
    seq: u8,
    rng: SplitMix64,
    repeat: Option<(proto::MavMessage, proto::MavMessage)>,
    parser: FrameParser,
    /// What it received.
    pub counters: ForeignCounters,
}

impl ForeignLeader {
    /// The node of system id `system_id`, positions about `home`.
    pub fn new(cfg: ForeignLeaderConfig, system_id: u8, home: proto::rover::Home) -> Self {
        Self {
            interval: 1.0 / cfg.rate,
            rng: SplitMix64::seed_from_u64(cfg.seed ^ 0x9E37_79B9_7F4A_7C15),
            cfg,
            system_id,
            home,
            next_sample: 0,
            next_sample_at: 0.0,
            queued: Default::default(),
            next_heartbeat: 0.0,
            seq: 0,
            repeat: None,
            parser: FrameParser::new(),
            counters: ForeignCounters::default(),
        }
    }

    /// Uniform in [0, 1), from the top 53 bits of a SplitMix64 draw.
    fn random(&mut self) -> f64 {
        (self.rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Its state at its clock `t` [s]: position, velocity, heading.
    pub fn state(&self, t: f64) -> ([f64; 2], [f64; 2], f64) {
        let (r, w) = (self.cfg.radius, self.cfg.turn_rate);
        if t < self.cfg.start {
            return ([0.0; 2], [0.0; 2], 0.0);
        }
        let a = w * (t - self.cfg.start);
        let (s, c) = a.sin_cos();
        ([r * s, r * (1.0 - c)], [r * w * c, r * w * s], a)
    }

    fn frame(&mut self, msg: &proto::MavMessage) -> Vec<u8> {
        let bytes = proto::frame::encode_v2(msg, self.system_id, 1, self.seq);
        self.seq = self.seq.wrapping_add(1);
        bytes
    }

    /// When it next has something to send [s, its clock].
    pub fn next_due(&self) -> f64 {
        let queued = self.queued.front().map_or(f64::INFINITY, |q| q.0);
        queued.min(self.next_sample_at).min(self.next_heartbeat)
    }

    /// Everything due by its clock `t`, as frames in sending order.
    pub fn step(&mut self, t: f64) -> Vec<Vec<u8>> {
        use proto::dialect::{
            MavAutopilot, MavModeFlag, MavState, MavType, ATTITUDE_DATA, HEARTBEAT_DATA,
        };
        let mut out = Vec::new();
        if t >= self.next_heartbeat {
            self.next_heartbeat += 1.0;
            let hb = proto::MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_GROUND_ROVER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            });
            out.push(self.frame(&hb));
        }
        while t >= self.next_sample_at {
            let at = self.next_sample_at;
            self.next_sample += 1;
            self.next_sample_at = self.next_sample as f64 * self.interval;
            let stopped = self
                .cfg
                .faults
                .iter()
                .any(|f| matches!(*f, SampleFault::Stop { from, to } if at >= from && at < to));
            if stopped {
                continue;
            }
            let (mut p, v, heading) = self.state(at);
            let mut ms = self.cfg.boot_ms as f64 + at * 1000.0;
            let once = |when: f64| at >= when && at < when + self.interval;
            let mut repeating = false;
            for f in &self.cfg.faults {
                match *f {
                    SampleFault::Teleport { at: when, by } if once(when) => {
                        p = [p[0] + by[0], p[1] + by[1]];
                    }
                    SampleFault::Backwards { at: when, by } if once(when) => ms -= by * 1000.0,
                    SampleFault::Future { from, to, by } if at >= from && at < to => {
                        ms += by * 1000.0
                    }
                    SampleFault::Repeat { from, to } if at >= from && at < to => repeating = true,
                    _ => {}
                }
            }
            let ms = ms.round().max(0.0) as u32;
            let k = proto::rover::Kinematics {
                time_boot_ms: ms,
                position: p,
                velocity: v,
                heading,
            };
            let fresh = (
                proto::rover::global_position_int(&self.home, &k),
                proto::MavMessage::ATTITUDE(ATTITUDE_DATA {
                    time_boot_ms: ms,
                    yaw: heading.sin().atan2(heading.cos()) as f32,
                    yawspeed: self.cfg.turn_rate as f32,
                    ..ATTITUDE_DATA::default()
                }),
            );
            let (gpi, att) = if repeating {
                self.repeat.get_or_insert(fresh).clone()
            } else {
                self.repeat = None;
                fresh
            };
            let frames = vec![self.frame(&gpi), self.frame(&att)];
            let send_at = at + self.cfg.jitter * self.random();
            // In order, as one process sends them.
            let send_at = self.queued.back().map_or(send_at, |q| send_at.max(q.0));
            self.queued.push_back((send_at, frames));
            self.counters.samples += 1;
        }
        while self.queued.front().is_some_and(|q| q.0 <= t) {
            out.extend(self.queued.pop_front().unwrap().1);
        }
        out
    }

    /// Takes in bytes from the ground station at its clock `t`; returns its answers.
    #[allow(deprecated)] // REQUEST_DATA_STREAM
    pub fn receive(&mut self, _t: f64, bytes: &[u8]) -> Vec<Vec<u8>> {
        use proto::dialect::{MavCmd, MavResult, COMMAND_ACK_DATA};
        use proto::MavMessage as M;
        self.parser.push(bytes);
        let mut out = Vec::new();
        for frame in self.parser.finish() {
            self.counters.frames += 1;
            let Ok(msg) = frame.decode() else { continue };
            match msg {
                M::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                    self.counters.set_interval += 1;
                    let result = match self.cfg.answer {
                        StreamAnswer::Ignore => continue,
                        StreamAnswer::Accept => {
                            if c.param1 == 33.0 && c.param2 > 0.0 {
                                self.set_interval(f64::from(c.param2) * 1e-6);
                            }
                            MavResult::MAV_RESULT_ACCEPTED
                        }
                        StreamAnswer::Unsupported => MavResult::MAV_RESULT_UNSUPPORTED,
                    };
                    let ack = M::COMMAND_ACK(COMMAND_ACK_DATA {
                        command: c.command,
                        result,
                        target_system: frame.sysid(),
                        target_component: frame.compid(),
                        ..COMMAND_ACK_DATA::default()
                    });
                    out.push(self.frame(&ack));
                }
                M::COMMAND_LONG(_) => self.counters.commands += 1,
                M::REQUEST_DATA_STREAM(r) => {
                    self.counters.data_streams += 1;
                    if self.cfg.answer != StreamAnswer::Ignore
                        && r.req_stream_id
                            == proto::dialect::MavDataStream::MAV_DATA_STREAM_POSITION
                        && r.req_message_rate > 0
                    {
                        self.set_interval(1.0 / f64::from(r.req_message_rate));
                    }
                }
                M::SET_POSITION_TARGET_LOCAL_NED(_) | M::SET_POSITION_TARGET_GLOBAL_INT(_) => {
                    self.counters.setpoints += 1
                }
                _ => {}
            }
        }
        out
    }

    fn set_interval(&mut self, interval: f64) {
        let interval = interval.clamp(1e-3, 10.0);
        // The next sample keeps its time; those after follow the new interval.
        let k = (self.next_sample_at / interval).ceil() as u64;
        self.interval = interval;
        self.next_sample = k;
        self.next_sample_at = k as f64 * interval;
    }
}
