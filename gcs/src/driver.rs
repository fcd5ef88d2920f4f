//! Drives the ground-station core for any shell: the real-time one over sockets and serial
//! lines ([`crate::net`]) and the network world on virtual time ([`crate::netsim`]). It owns
//! the core ([`GroundStation`]), the framer (one sequence counter and signing stream), the
//! [`Router`] and the run's files ([`RunOutputs`]); the shell owns the clock and the links,
//! hands in each received frame with its arrival time, and sends the frames that come back.
//! Both shells therefore run one and the same message path.
//!
//! Time: `now` is seconds on the ground station's clock (from the run's start), `unix_micros`
//! the wall clock that stamps the tlog and signatures; in the network world both are virtual.

use crate::controls::Command;
use crate::outputs::{status_table, LinkStats, NetOutcome, RunOutputs};
use crate::view::tty::StatusScreen;
use proto::contract::{StationClock, GCS_COMPONENT_ID};
use proto::frame::RawFrame;
use proto::signing::{Framer, Signer, SigningKey, Verifier};
use proto::MavMessage;
use station::commander::HoldCause;
use station::config::Scenario;
use station::ground::{GroundStation, OperatorAction, Outgoing, StationConfig};
use station::predictor::PredictorKind;
use station::router::{tool_relay, Dest, Router, ToolRelayStats};
use std::net::SocketAddr;

/// How the ground station of a run is set up.
#[derive(Debug, Clone)]
pub struct DriverConfig {
    /// The scenario.
    pub scenario: Scenario,
    /// Predictor to run.
    pub predictor: PredictorKind,
    /// Identity and timing.
    pub station: StationConfig,
    /// MAVLink 2 signing key: sign everything sent, accept only correctly signed frames.
    pub signing_key: Option<SigningKey>,
    /// Start the scenario after this long [s] even if not every vehicle is up.
    pub wait: f64,
    /// Print the status table to stderr once a second.
    pub status: bool,
}

impl DriverConfig {
    /// What a ground station's setup must pass, whichever shell runs it: its system id is not
    /// a robot's, the delay is a whole number of setpoint periods (the predictions go out at
    /// that rate), and the predictor runs on what the leader sends.
    pub fn check(&self) -> anyhow::Result<()> {
        let id = self.station.system_id;
        let robots: Vec<u8> = self.scenario.robots().map(|r| r.system_id).collect();
        if id == 0 || robots.contains(&id) {
            anyhow::bail!(
                "--system-id {id} must be 1..=255 and not a robot's (the scenario's are {robots:?})"
            );
        }
        let period = self.station.setpoint_period;
        let steps = self.scenario.delay / period;
        if (steps - steps.round()).abs() > 1e-6 {
            anyhow::bail!(
                "the delay {} s must be a whole number of setpoint periods (1 / --rate = {period} s)",
                self.scenario.delay
            );
        }
        self.scenario.check_predictor(self.predictor)
    }

    /// The network world's ground station for `scenario` running `predictor`: the default
    /// identity and timing, unsigned, a 10 s wait for the vehicles, no status table.
    pub fn simulated(scenario: Scenario, predictor: PredictorKind) -> Self {
        Self {
            scenario,
            predictor,
            station: StationConfig::default(),
            signing_key: None,
            wait: 10.0,
            status: false,
        }
    }
}

/// A frame to send.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Outbound {
    /// Index of the link to send it on.
    pub link: usize,
    /// Where on that link.
    pub dest: Dest,
    /// The frame's bytes.
    pub bytes: Vec<u8>,
}

/// Where a run is: the one state machine both shells drive through [`StationDriver::poll`]
/// and [`StationDriver::next_deadline`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunPhase {
    /// Waiting for the vehicles, then running the formation, until [`StationDriver::phase_over`]
    /// says the scenario has run to its end.
    Running,
    /// Every vehicle is being put in HOLD ([`StationDriver::begin_exit`]), until each answered
    /// or the commander's bounded wait is over.
    Exiting,
}

/// The ground station between a shell's clock and links.
#[derive(Debug)]
pub struct StationDriver {
    station: GroundStation,
    phase: RunPhase,
    framer: Framer,
    router: Router,
    outputs: RunOutputs,
    wait: f64,
    status: bool,
    lost_after: f64,
    next_second: f64,
    /// The scenario's vehicles, leader first.
    vehicle_ids: Vec<u8>,
    warned_overload: bool,
    /// What the tools on the forward endpoints sent, and what was relayed.
    tools: ToolRelayStats,
    /// Where the once-a-second status goes.
    screen: StatusScreen,
}

impl StationDriver {
    /// A ground station for `cfg` whose link `i` serves the system ids `links[i]`, writing
    /// into `outputs`.
    pub fn new(cfg: &DriverConfig, links: &[Vec<u8>], outputs: RunOutputs) -> Self {
        let mut station = GroundStation::new(&cfg.scenario, cfg.predictor, cfg.station);
        let signer = cfg.signing_key.clone().map(|k| Signer::new(k, 0));
        if let Some(k) = &cfg.signing_key {
            station.set_verifier(Verifier::new(k.clone(), false));
        }
        Self {
            station,
            phase: RunPhase::Running,
            framer: Framer::new(cfg.station.system_id, GCS_COMPONENT_ID, signer),
            router: Router::new(links),
            outputs,
            wait: cfg.wait,
            status: cfg.status,
            lost_after: cfg.station.lost_after,
            next_second: 1.0,
            vehicle_ids: cfg.scenario.robots().map(|r| r.system_id).collect(),
            warned_overload: false,
            tools: ToolRelayStats::default(),
            screen: StatusScreen::detect(),
        }
    }

    /// The core.
    pub fn station(&self) -> &GroundStation {
        &self.station
    }

    /// One frame that arrived at `now` on `link` from `from`. It is logged as received,
    /// signature and all, whatever happens next; routes are learnt only if the core accepts
    /// it.
    pub fn receive(
        &mut self,
        now: f64,
        unix_micros: u64,
        link: usize,
        frame: &RawFrame,
        from: Option<SocketAddr>,
    ) -> anyhow::Result<()> {
        self.outputs.frame(unix_micros, frame.bytes())?;
        let sysid = frame.sysid();
        if !self.router.admits(sysid, link) {
            self.station.count_wrong_sender(sysid);
            return Ok(());
        }
        // A second source for a live route is neither believed nor routed to.
        let vouched = self.station.verifying();
        if let Some((live, other, first)) = self.router.conflict(sysid, link, from, now, vouched) {
            let leader = sysid == self.vehicle_ids.first().copied().unwrap_or(0);
            if first {
                tracing::warn!(sysid, %live, %other, leader, "a second source speaks for a live vehicle");
            }
            self.station.note_route_conflict(
                now,
                sysid,
                live.to_string(),
                other.to_string(),
                first,
            );
            return Ok(());
        }
        if self.station.handle_frame(now, frame, unix_micros) {
            if let Some(old) = self.router.learn(sysid, link, from, now) {
                let to = station::router::Route::at(link, from);
                self.station
                    .note_route_moved(now, sysid, old.to_string(), to.to_string());
            }
        }
        Ok(())
    }

    /// One frame from a tool on a forward endpoint (MAVProxy, QGroundControl): a command or
    /// parameter message for a vehicle of the fleet (or all of them) is relayed byte for byte
    /// on that vehicle's route and logged; everything else (setpoints included) goes nowhere.
    /// Both are counted ([`StationDriver::tool_stats`]). The frame is not the core's business:
    /// it is neither taken as telemetry nor a route to learn. The vehicle's answer comes back
    /// as any of its frames, and the forward tap copies it to the tools.
    pub fn from_tool(
        &mut self,
        unix_micros: u64,
        frame: &RawFrame,
    ) -> anyhow::Result<Vec<Outbound>> {
        let fate = tool_relay(frame, &self.vehicle_ids);
        self.tools.count(frame, fate);
        let mut out = Vec::new();
        if let Ok(target) = fate {
            // Logged, but not tapped: the tool does not need its own frame back.
            self.outputs.log_frame(unix_micros, frame.bytes())?;
            for r in self.router.routes(target) {
                out.push(Outbound {
                    link: r.link,
                    dest: r.dest,
                    bytes: frame.bytes().to_vec(),
                });
            }
        }
        Ok(out)
    }

    /// The operator's `command` at `now` ([`crate::controls`]): a toggle becomes a hold or a
    /// release of that vehicle; an id the station does not command is logged and ignored.
    /// The status is redrawn at the next poll, not a second later.
    pub fn operate(&mut self, now: f64, command: Command) -> anyhow::Result<()> {
        let action = match command {
            Command::Act(a) => a,
            Command::Toggle(id) => match self.station.commander().vehicles().get(&id) {
                Some(v) if v.holds.contains(&HoldCause::Operator) => OperatorAction::Release(id),
                Some(_) => OperatorAction::Hold(id),
                None => {
                    crate::view::tty::set_prompt(format!("no vehicle sysid={id} to hold"));
                    return self.outputs.event(&format!(
                        "{now:.3} operator: sysid={id} is not a vehicle this station commands"
                    ));
                }
            },
        };
        self.station.operate(now, action);
        self.outputs.record(&mut self.station)?;
        self.next_second = self.next_second.min(now);
        Ok(())
    }

    /// What the tools sent and what became of it.
    pub fn tool_stats(&self) -> &ToolRelayStats {
        &self.tools
    }

    /// Notes that `frames` received frames waited to be taken in at once.
    pub fn note_backlog(&mut self, frames: usize) {
        self.station.note_backlog(frames);
    }

    /// True once the scenario has run to its end.
    pub fn finished(&self, now: f64) -> bool {
        self.station.finished(now)
    }

    /// The run's phase.
    pub fn phase(&self) -> RunPhase {
        self.phase
    }

    /// True once the phase is over at `now`: running, the scenario has run to its end; exiting,
    /// every vehicle answered its HOLD or the wait is over.
    pub fn phase_over(&self, now: f64) -> bool {
        match self.phase {
            RunPhase::Running => self.station.finished(now),
            RunPhase::Exiting => self.station.exit_done(now),
        }
    }

    /// Station time by which [`StationDriver::poll`] must be called again: running, the core's
    /// next heartbeat or tick, the next once-a-second flush, the end of the wait for vehicles;
    /// exiting, the commander's next retry.
    pub fn next_deadline(&self) -> f64 {
        if self.phase == RunPhase::Exiting {
            return self.station.commander().next_deadline();
        }
        let mut t = self.station.next_deadline().min(self.next_second);
        if !self.station.begun() {
            // The last vehicle just came up, or the last stock follower was armed (a frame
            // came in): begin at once.
            if self.station.ready_to_begin() {
                return 0.0;
            }
            if !self.station.all_up() {
                t = t.min(self.wait);
            }
            if self.station.stock_arming() {
                t = t.min(self.arming_deadline());
            }
        }
        t
    }

    /// Everything due at `now`. Running: starts the scenario once every vehicle is up (or the
    /// wait is over), runs the core, frames and logs what it sends, writes events and trace
    /// rows, and once a second flushes the files, logs changed drop counters and prints the
    /// status table (`links` gives the links' counters for those). Exiting: the HOLDs and their
    /// retries. Returns the frames to send.
    pub fn poll(
        &mut self,
        now: f64,
        unix_micros: u64,
        links: impl FnOnce() -> Vec<LinkStats>,
    ) -> anyhow::Result<Vec<Outbound>> {
        if self.phase == RunPhase::Exiting {
            let outgoing = self.station.poll_exit(now);
            let out = self.send(outgoing, unix_micros)?;
            self.outputs.record(&mut self.station)?;
            return Ok(out);
        }
        // What the frames taken in since the last poll did, logged before the begin they
        // may have brought about.
        self.outputs.record(&mut self.station)?;
        self.begin_if_ready(now)?;
        let mut outgoing = self.station.poll(now);
        // Each heartbeat comes with the station's clock against the wall clock, which only
        // the driver holds both of: vehicles put times of validity on their own clocks with it.
        if let Some(i) = outgoing
            .iter()
            .position(|o| matches!(o.message, MavMessage::HEARTBEAT(_)))
        {
            outgoing.insert(
                i + 1,
                Outgoing {
                    target_system: 0,
                    message: StationClock::at(now, unix_micros).encode(),
                },
            );
        }
        let out = self.send(outgoing, unix_micros)?;
        self.outputs.record(&mut self.station)?;
        self.once_a_second(now, links)?;
        Ok(out)
    }

    /// Frames, signs and logs `outgoing`, returning where each frame goes.
    fn send(&mut self, outgoing: Vec<Outgoing>, unix_micros: u64) -> anyhow::Result<Vec<Outbound>> {
        let mut out = Vec::new();
        for o in outgoing {
            if !self.framer.signs() {
                let bytes = self.framer.frame(&o.message, unix_micros);
                self.route(o.target_system, bytes, unix_micros, &mut out)?;
                continue;
            }
            // Signed, every vehicle gets a stream of its own (signing link id = its system
            // id), a broadcast a copy on each: so no frame meant for one vehicle, replayed to
            // another, can touch the stream the other's own frames come on.
            let targets = match o.target_system {
                0 => self.vehicle_ids.clone(),
                id => vec![id],
            };
            for id in targets {
                let bytes = self.framer.frame_on(&o.message, id, unix_micros);
                self.route(id, bytes, unix_micros, &mut out)?;
            }
        }
        Ok(out)
    }

    /// Once a second: flushes the files, logs changed drop counters, warns of overload and
    /// prints the status table.
    fn once_a_second(
        &mut self,
        now: f64,
        links: impl FnOnce() -> Vec<LinkStats>,
    ) -> anyhow::Result<()> {
        if now >= self.next_second {
            self.next_second += 1.0;
            self.outputs.flush()?;
            let stats = links();
            self.outputs.drops(now, &self.station, &stats)?;
            if self.station.degraded() && !self.warned_overload {
                self.warned_overload = true;
                let load = self.station.load();
                let line = format!(
                    "{now:.3} overload: cannot keep up ({} of {} ticks late, at most {:.0} ms; \
                     vehicle lag up to {:.0} ms)",
                    load.late_ticks,
                    load.ticks,
                    load.max_lateness * 1e3,
                    self.station.max_vehicle_lag() * 1e3
                );
                tracing::warn!("{line}");
                self.outputs.event(&line)?;
            }
            if self.status {
                let mut table = status_table(&self.station, now, &stats);
                let t = &self.tools;
                if t.relayed + t.not_relayed() > 0 {
                    table.push_str(&format!(
                        "tools: relayed {} {:?}, not relayed {}\n",
                        t.relayed,
                        t.relayed_by_message,
                        t.not_relayed()
                    ));
                }
                // In place on a terminal, one compact line otherwise (crate::view::tty).
                self.screen.show(&self.station, now, &table);
            }
        }
        Ok(())
    }

    /// Ends the formation at `now`: from now on [`StationDriver::poll`] puts every vehicle in
    /// HOLD, until [`StationDriver::phase_over`] (every vehicle answered, or the commander's
    /// bounded wait is over).
    pub fn begin_exit(&mut self, now: f64) -> anyhow::Result<()> {
        self.phase = RunPhase::Exiting;
        self.station.begin_exit(now);
        self.outputs.event(&format!(
            "{now:.3} exit: HOLD to every vehicle, waiting up to {:.1} s for the answers",
            self.station.commander().exit_wait()
        ))
    }

    /// Logs `bytes` as sent and queues them for every route to `target_system`.
    fn route(
        &mut self,
        target_system: u8,
        bytes: Vec<u8>,
        unix_micros: u64,
        out: &mut Vec<Outbound>,
    ) -> anyhow::Result<()> {
        self.outputs.frame(unix_micros, &bytes)?;
        for r in self.router.routes(target_system) {
            out.push(Outbound {
                link: r.link,
                dest: r.dest,
                bytes: bytes.clone(),
            });
        }
        Ok(())
    }

    fn begin_if_ready(&mut self, now: f64) -> anyhow::Result<()> {
        // Every vehicle up means every handshake began: its commands go out in this poll,
        // ahead of the first setpoints on the same ordered link, so those land on a vehicle
        // already armed in FORMATION.
        // Stock followers still arming (a firmware whose EKF is not ready yet) are waited
        // for, up to the arming timeout after the wait for vehicles.
        let up = self.station.all_up() || now >= self.wait;
        let armed = !self.station.stock_arming() || now >= self.arming_deadline();
        if self.station.begun() || !(up && armed) {
            return Ok(());
        }
        if !self.station.all_up() {
            tracing::warn!(
                "starting without every vehicle up after waiting {} s",
                self.wait
            );
        }
        if self.station.stock_arming() {
            tracing::warn!("starting with stock followers still arming after {now:.1} s");
            self.outputs.event(&format!(
                "{now:.3} starting with stock followers still arming (arming timeout {:.0} s)",
                self.station.commander().arm_timeout()
            ))?;
        }
        self.station.begin(now);
        self.outputs.event(&format!(
            "{now:.3} begin predictor={}",
            self.station.predictor()
        ))
    }

    /// Station time by which the scenario begins even with stock followers still arming:
    /// the wait for vehicles plus the arming timeout.
    fn arming_deadline(&self) -> f64 {
        self.wait + self.station.commander().arm_timeout()
    }

    /// Pushes the files written so far to disk.
    pub fn flush(&mut self) -> anyhow::Result<()> {
        self.outputs.flush()
    }

    /// Ends the run at `now`: flushes and writes the reports (see [`RunOutputs::finish`]).
    pub fn finish(
        mut self,
        now: f64,
        links: &[LinkStats],
        extra: serde_json::Map<String, serde_json::Value>,
        interrupted: bool,
    ) -> anyhow::Result<NetOutcome> {
        let mut extra = extra;
        extra.insert("tools".into(), serde_json::to_value(&self.tools)?);
        // The events of the last frames taken in (the exit's answers).
        self.outputs.record(&mut self.station)?;
        self.outputs.finish(
            &self.station,
            now,
            self.lost_after,
            links,
            extra,
            interrupted,
        )
    }
}
