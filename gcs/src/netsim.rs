//! The network world: the whole message path of a networked run on virtual time. The real
//! ground-station driver ([`StationDriver`]: core, router, framer, signing, outputs), the real
//! vehicle nodes ([`VehicleNode`]: inbox, staleness, coast and hold, signing) and, between
//! each vehicle and the ground station, the link emulator's fault core ([`FaultyLine`]) in
//! each direction, with real MAVLink 2 frames encoded, carried as bytes and parsed again on
//! arrival. Nothing sleeps and nothing reads a clock: the world jumps from one deadline to the
//! next (a vehicle's 1 ms step, a frame's release, the ground station's next tick), so a run
//! is deterministic (same config and seed, same bytes) and far faster than real time.
//!
//! Topology, as `gcs up` builds it: every vehicle has its own link; the leader's is
//! undelayed, each follower's delays the ground station's frames by the scenario's `r` (plus
//! any configured delay on the way up) and applies the configured faults. Link `i` of the
//! driver is vehicle `i` (leader first, then followers in scenario order).
//!
//! Tests drive it like quinn-proto's `Pair`: run to an instant, act (kill or restart a
//! vehicle, hand it a forged frame), run on.

use crate::driver::{DriverConfig, RunPhase, StationDriver};
pub use crate::foreign::{
    ForeignCounters, ForeignLeader, ForeignLeaderConfig, SampleFault, StreamAnswer,
};
use crate::outputs::{LinkStats, NetOutcome, RunOutputs};
use anyhow::Context;
use link_emu::link::{Direction, DirectionConfig, FaultConfig, FaultStats, FaultyLine};
use proto::autopilot::Autopilot;
use proto::frame::{FrameParser, ParserStats, RawFrame};
use proto::transport::TransportStats;
use serde_json::json;
use station::router::Dest;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;
use vehicle_sim::commands::CommandCounters;
use vehicle_sim::inbox::DropCounters;
use vehicle_sim::node::{NodeConfig, VehicleNode, DEFAULT_CLOCK_SKEW};
use vehicle_sim::params::ParamCounters;
use vehicle_sim::{RuntimeConfig, VehicleConfig};

/// The virtual wall clock's epoch: 2026-01-01 00:00:00 UTC [µs since the UNIX epoch]. The
/// tlog's timestamps and the signatures' times are this plus the virtual time.
pub const EPOCH_UNIX_MICROS: u64 = 1_767_225_600_000_000;

/// The faults of one vehicle's link.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LinkFaults {
    /// Ground station to vehicle.
    pub down: FaultConfig,
    /// Vehicle to ground station.
    pub up: FaultConfig,
    /// Extra constant delay vehicle to ground station (default 0).
    pub delay_up: Duration,
    /// Seed of the link's fault decisions (each direction derives its own, as `link-emu`).
    pub seed: u64,
}

/// How the network world is set up.
#[derive(Debug, Clone)]
pub struct NetWorldConfig {
    /// The ground station (scenario, predictor, timing, signing key).
    pub driver: DriverConfig,
    /// Every vehicle's runtime timing (step, telemetry rate, coast and hold).
    pub runtime: RuntimeConfig,
    /// Faults per follower, in scenario order (missing entries: none). The leader's link is
    /// always clean and undelayed, as in `gcs up`.
    pub follower_links: Vec<LinkFaults>,
    /// Output folder.
    pub out: PathBuf,
}

impl NetWorldConfig {
    /// The network world of `cfg`'s scenario as its file describes it: each follower's link
    /// with the faults of its `link` table (or the scenario's `[link]`), every vehicle with
    /// the default runtime timing of `vehicle-sim`.
    pub fn for_scenario(driver: DriverConfig, out: PathBuf) -> anyhow::Result<Self> {
        let follower_links = driver
            .scenario
            .followers
            .iter()
            .map(|f| {
                let l = f.link.resolve().context("link options")?;
                Ok(LinkFaults {
                    down: l.faults_down,
                    up: l.faults_up,
                    delay_up: l.delay_up,
                    seed: l.seed,
                })
            })
            .collect::<anyhow::Result<_>>()?;
        Ok(Self {
            driver,
            runtime: RuntimeConfig::default(),
            follower_links,
            out,
        })
    }
}

/// What one vehicle saw, from its own side of the link.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct VehicleSide {
    /// Its frame parser's counters (`frames_ok`: frames that arrived valid).
    pub parser: ParserStats,
    /// Setpoints it let through.
    pub setpoints: u64,
    /// Setpoints that arrived before they were due and waited.
    pub early: u64,
    /// What it dropped, by reason.
    pub drops: DropCounters,
    /// Commands it answered, by result.
    pub commands: CommandCounters,
    /// What its parameter protocol did.
    pub params: ParamCounters,
}

/// What a network-world run produced: what `gcs up` reports, plus what only a world that
/// sees both ends can know.
#[derive(Debug)]
pub struct NetWorldOutcome {
    /// The ground station's outcome, as a real run's.
    pub net: NetOutcome,
    /// Each vehicle's own counters, by system id (of its latest incarnation).
    pub vehicles: BTreeMap<u8, VehicleSide>,
    /// Each vehicle's link counters (down, up) by system id, with the frames still in flight.
    pub links: BTreeMap<u8, LinkReport>,
}

/// The counters of one vehicle's link at the end of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkReport {
    /// Ground station to vehicle.
    pub down: FaultStats,
    /// Frames still in flight down.
    pub down_pending: u64,
    /// Vehicle to ground station.
    pub up: FaultStats,
    /// Frames still in flight up.
    pub up_pending: u64,
}

/// One simulated vehicle with its link.
struct SimVehicle {
    config: VehicleConfig,
    node_cfg: NodeConfig,
    /// `None` while the vehicle is down (killed, or not started yet).
    node: Option<VehicleNode>,
    /// Virtual time of its local clock's zero [µs].
    origin: u64,
    down: FaultyLine,
    up: FaultyLine,
    /// The vehicle's parser of what arrives down (its socket's). Like its setpoint and drop
    /// counters, it starts from zero when the vehicle restarts, as a real process's do.
    rx_parser: FrameParser,
    /// The ground station's parser of what arrives up over this link.
    station_parser: FrameParser,
}

impl SimVehicle {
    /// Virtual time of its next step [µs], if it is running.
    fn next_step(&self) -> Option<u64> {
        self.node
            .as_ref()
            .map(|n| self.origin + (n.time() * 1e6).round() as u64)
    }

    /// Its local time at virtual time `now_us` [s].
    fn local(&self, now_us: u64) -> f64 {
        now_us.saturating_sub(self.origin) as f64 * 1e-6
    }
}

/// The whole networked system on virtual time.
pub struct NetWorld {
    now_us: u64,
    driver: StationDriver,
    /// Virtual time of the ground station's clock's zero [µs] (it starts again with it).
    station_origin: u64,
    driver_cfg: DriverConfig,
    links: Vec<Vec<u8>>,
    vehicles: Vec<SimVehicle>,
    scratch: Vec<Vec<u8>>,
    /// With an external leader: the foreign node on the leader's link (link 0), in place of
    /// a vehicle of ours.
    foreign: Option<ForeignLeader>,
}

impl std::fmt::Debug for NetWorld {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NetWorld")
            .field("now_us", &self.now_us)
            .finish_non_exhaustive()
    }
}

/// `d` in whole microseconds, rounded up: the world's clock ticks in microseconds, and a
/// frame due within a microsecond is released at its end, never before it is due.
fn micros(d: Duration) -> u64 {
    u64::try_from(d.as_nanos().div_ceil(1000)).unwrap_or(u64::MAX)
}

impl NetWorld {
    /// The world at virtual time 0: every vehicle just started, nothing sent yet. An external
    /// leader is the default [`ForeignLeaderConfig`] (the paper's circle).
    pub fn new(cfg: &NetWorldConfig) -> anyhow::Result<Self> {
        Self::with_foreign_leader(cfg, ForeignLeaderConfig::default())
    }

    /// As [`NetWorld::new`], an external leader being `foreign` (ignored when the scenario's
    /// leader is ours).
    pub fn with_foreign_leader(
        cfg: &NetWorldConfig,
        foreign: ForeignLeaderConfig,
    ) -> anyhow::Result<Self> {
        let scenario = &cfg.driver.scenario;
        cfg.driver.check()?;
        let outputs = RunOutputs::create(&cfg.out, scenario.followers.len())?;
        let robots: Vec<_> = scenario.robots().collect();
        let links: Vec<Vec<u8>> = robots.iter().map(|r| vec![r.system_id]).collect();
        let driver = StationDriver::new(&cfg.driver, &links, outputs);

        let delay = Duration::from_secs_f64(scenario.delay);
        let mut vehicles = Vec::new();
        for (i, robot) in robots.iter().enumerate() {
            let (faults, down_delay) = match i {
                0 => (LinkFaults::default(), Duration::ZERO),
                _ => (
                    cfg.follower_links.get(i - 1).cloned().unwrap_or_default(),
                    delay,
                ),
            };
            let line = |delay, f: FaultConfig, dir: Direction| {
                FaultyLine::new(
                    DirectionConfig { delay, baud: None },
                    f,
                    dir.seed(faults.seed),
                )
                .with_context(|| format!("link of sysid {}", robot.system_id))
            };
            let node_cfg = NodeConfig {
                system_id: robot.system_id,
                gcs_system_id: cfg.driver.station.system_id,
                signing_key: cfg.driver.signing_key.clone(),
                link_id: 0,
                runtime: cfg.runtime,
                clock_skew: DEFAULT_CLOCK_SKEW,
                // Booted disarmed in HOLD, as real vehicles are: the ground station arms them.
                autostart: false,
                operators: Vec::new(),
                home: scenario.home,
                // The leader is ours; each follower runs the autopilot its scenario declares.
                autopilot: match i {
                    0 => Autopilot::Formation,
                    _ => scenario.followers[i - 1].autopilot,
                },
                ..NodeConfig::default()
            };
            vehicles.push(SimVehicle {
                node: Some(VehicleNode::new(
                    &robot.vehicle,
                    &node_cfg,
                    EPOCH_UNIX_MICROS,
                )),
                config: robot.vehicle.clone(),
                node_cfg,
                origin: 0,
                down: line(down_delay, faults.down.clone(), Direction::Down)?,
                up: line(faults.delay_up, faults.up.clone(), Direction::Up)?,
                rx_parser: FrameParser::new(),
                station_parser: FrameParser::new(),
            });
        }
        Ok(Self {
            now_us: 0,
            driver,
            station_origin: 0,
            driver_cfg: cfg.driver.clone(),
            links,
            vehicles,
            scratch: Vec::new(),
            foreign: scenario
                .external
                .map(|_| ForeignLeader::new(foreign, scenario.leader.system_id, scenario.home)),
        })
        .map(|mut w: Self| {
            if w.foreign.is_some() {
                // Link 0 is the foreign node's: no vehicle of ours runs there.
                w.vehicles[0].node = None;
            }
            w
        })
    }

    /// The foreign leader's node, with an external leader.
    pub fn foreign_leader(&self) -> Option<&ForeignLeader> {
        self.foreign.as_ref()
    }

    /// Virtual time since the start.
    pub fn now(&self) -> Duration {
        Duration::from_micros(self.now_us)
    }

    /// The ground station's driver (its core, for inspection).
    pub fn driver(&self) -> &StationDriver {
        &self.driver
    }

    fn index(&self, sysid: u8) -> usize {
        self.vehicles
            .iter()
            .position(|v| v.node_cfg.system_id == sysid)
            .unwrap_or_else(|| panic!("no vehicle with system id {sysid} in the scenario"))
    }

    /// The node of vehicle `sysid`, if it is running.
    pub fn vehicle(&self, sysid: u8) -> Option<&VehicleNode> {
        self.vehicles[self.index(sysid)].node.as_ref()
    }

    /// The operator's `command` now, as `gcs up` takes it from the terminal's keys or a
    /// signal ([`crate::controls`]).
    pub fn operate(&mut self, command: crate::controls::Command) -> anyhow::Result<()> {
        let now = self.station_now();
        self.driver.operate(now, command)
    }

    /// Pushes the ground station's files written so far to disk (they are flushed once a
    /// second anyway), e.g. to read the frames it has sent from its tlog.
    pub fn flush(&mut self) -> anyhow::Result<()> {
        self.driver.flush()
    }

    /// Starts the ground station afresh now, as a new process after `kill -9`: its clock
    /// from zero, no vehicle known, writing its files into `out`. What the old one had not
    /// flushed is lost, as it would be.
    pub fn restart_station(&mut self, out: &std::path::Path) -> anyhow::Result<()> {
        let outputs = RunOutputs::create(out, self.driver_cfg.scenario.followers.len())?;
        self.driver = StationDriver::new(&self.driver_cfg, &self.links, outputs);
        self.station_origin = self.now_us;
        for v in &mut self.vehicles {
            v.station_parser = FrameParser::new();
        }
        Ok(())
    }

    /// The ground station's clock now [s].
    fn station_now(&self) -> f64 {
        (self.now_us - self.station_origin) as f64 * 1e-6
    }

    /// Virtual time of the ground station's next deadline [µs], rounded up.
    fn station_deadline(&self) -> u64 {
        let at = self.driver.next_deadline();
        self.station_origin + (at * 1e6).ceil().clamp(0.0, 1e15) as u64
    }

    /// Stops vehicle `sysid` at once, as `kill -9` would: it sends nothing more and what is
    /// on its way to it is lost on arrival.
    pub fn kill(&mut self, sysid: u8) {
        let i = self.index(sysid);
        let v = &mut self.vehicles[i];
        v.node = None;
        v.rx_parser = FrameParser::new();
    }

    /// Starts vehicle `sysid` afresh now, as a new process: initial state, clock from zero,
    /// empty replay and setpoint state.
    pub fn restart(&mut self, sysid: u8) {
        self.kill(sysid);
        let i = self.index(sysid);
        let unix = self.unix();
        let v = &mut self.vehicles[i];
        v.node = Some(VehicleNode::new(&v.config, &v.node_cfg, unix));
        v.origin = self.now_us;
    }

    /// Like [`NetWorld::restart`], with its node configured anew by `change` first (another
    /// ground-station id, say), for this and later restarts.
    pub fn restart_with(&mut self, sysid: u8, change: impl FnOnce(&mut NodeConfig)) {
        let i = self.index(sysid);
        change(&mut self.vehicles[i].node_cfg);
        self.restart(sysid);
    }

    /// Hands `bytes` to vehicle `sysid` now, as if they reached its socket from elsewhere
    /// (an attacker on its network), bypassing its link.
    pub fn deliver_to_vehicle(&mut self, sysid: u8, bytes: &[u8]) {
        let i = self.index(sysid);
        self.vehicle_receives(i, bytes);
    }

    /// Hands `bytes` to the ground station now, as if they arrived over vehicle `sysid`'s link
    /// from elsewhere (an attacker on that network), bypassing the link.
    pub fn deliver_to_station(&mut self, sysid: u8, bytes: &[u8]) -> anyhow::Result<()> {
        let i = self.index(sysid);
        self.station_receives(i, bytes)
    }

    /// Hands `bytes` to the ground station now as if they came from a tool on a forward
    /// endpoint (MAVProxy, say): commands and parameter requests for the fleet are relayed
    /// down the addressed vehicle's link, everything else is counted and goes nowhere.
    pub fn deliver_from_tool(&mut self, bytes: &[u8]) -> anyhow::Result<()> {
        let unix = self.unix();
        let mut parser = FrameParser::new();
        parser.push(bytes);
        let at = Duration::from_micros(self.now_us);
        for frame in parser.finish() {
            for o in self.driver.from_tool(unix, &frame)? {
                self.vehicles[o.link].down.push(at, o.bytes);
            }
        }
        Ok(())
    }

    fn unix(&self) -> u64 {
        EPOCH_UNIX_MICROS + self.now_us
    }

    fn vehicle_receives(&mut self, i: usize, bytes: &[u8]) {
        let now_us = self.now_us;
        if let (0, Some(f)) = (i, &mut self.foreign) {
            let at = Duration::from_micros(now_us);
            for reply in f.receive(now_us as f64 * 1e-6, bytes) {
                self.vehicles[0].up.push(at, reply);
            }
            return;
        }
        let unix = self.unix();
        let v = &mut self.vehicles[i];
        let local = v.local(now_us);
        let Some(node) = &mut v.node else { return };
        v.rx_parser.push(bytes);
        // A frame never spans datagrams.
        for frame in v.rx_parser.finish() {
            let received = node.on_frame(local, &frame, unix);
            for reply in received.replies {
                v.up.push(Duration::from_micros(now_us), reply);
            }
        }
    }

    fn station_receives(&mut self, i: usize, bytes: &[u8]) -> anyhow::Result<()> {
        let now = self.station_now();
        let unix = self.unix();
        let p = &mut self.vehicles[i].station_parser;
        p.push(bytes);
        let frames: Vec<RawFrame> = p.finish();
        for frame in frames {
            self.driver.receive(now, unix, i, &frame, None)?;
        }
        Ok(())
    }

    /// Releases every frame due by now, each to the side it travels to.
    fn deliver_due(&mut self) -> anyhow::Result<()> {
        let now = Duration::from_micros(self.now_us);
        for i in 0..self.vehicles.len() {
            while let Some(r) = self.vehicles[i].down.pop_due(now) {
                self.vehicle_receives(i, &r.packet.bytes);
            }
            while let Some(r) = self.vehicles[i].up.pop_due(now) {
                self.station_receives(i, &r.packet.bytes)?;
            }
        }
        Ok(())
    }

    /// Steps every running vehicle whose next step is due.
    fn step_vehicles(&mut self) {
        let now_us = self.now_us;
        let unix = self.unix();
        let mut out = std::mem::take(&mut self.scratch);
        for v in &mut self.vehicles {
            while v.next_step().is_some_and(|t| t <= now_us) {
                let Some(node) = &mut v.node else { break };
                node.step(unix, &mut out);
                for bytes in out.drain(..) {
                    v.up.push(Duration::from_micros(now_us), bytes);
                }
            }
        }
        self.scratch = out;
        if let Some(f) = &mut self.foreign {
            // Within a nanosecond: the world's clock is the due time rounded to microseconds.
            let t = now_us as f64 * 1e-6 + 1e-9;
            if f.next_due() <= t {
                for bytes in f.step(t) {
                    self.vehicles[0]
                        .up
                        .push(Duration::from_micros(now_us), bytes);
                }
            }
        }
    }

    fn link_stats(vehicles: &[SimVehicle]) -> Vec<LinkStats> {
        vehicles
            .iter()
            .map(|v| {
                (
                    format!("sim:sysid{}", v.node_cfg.system_id),
                    TransportStats {
                        parser: v.station_parser.stats(),
                        ..TransportStats::default()
                    },
                )
            })
            .collect()
    }

    fn poll_station(&mut self, now: f64) -> anyhow::Result<()> {
        let unix = self.unix();
        let vehicles = &self.vehicles;
        let outs = self.driver.poll(now, unix, || Self::link_stats(vehicles))?;
        let at = Duration::from_micros(self.now_us);
        for o in outs {
            debug_assert_eq!(o.dest, Dest::Remote, "simulated links are point to point");
            self.vehicles[o.link].down.push(at, o.bytes);
        }
        Ok(())
    }

    /// The earliest thing due after everything due now was done [µs].
    fn next_event(&self) -> u64 {
        let mut next = self.station_deadline();
        if let Some(f) = &self.foreign {
            next = next.min((f.next_due() * 1e6).ceil().clamp(0.0, 1e15) as u64);
        }
        for v in &self.vehicles {
            for t in [
                v.next_step(),
                v.down.next_due().map(micros),
                v.up.next_due().map(micros),
            ]
            .into_iter()
            .flatten()
            {
                next = next.min(t);
            }
        }
        next.max(self.now_us)
    }

    /// Runs until virtual time `until` or the end of the scenario, whichever comes first.
    pub fn run_until(&mut self, until: Duration) -> anyhow::Result<()> {
        let until = micros(until);
        loop {
            self.deliver_due()?;
            self.step_vehicles();
            // Frames sent now with no delay arrive now too.
            self.deliver_due()?;
            // The ground station's deadline is rounded up to the microsecond; it is due once
            // the clock reaches that microsecond, whatever the rounding.
            let due = self.station_deadline() <= self.now_us;
            let now = if due {
                self.station_now().max(self.driver.next_deadline())
            } else {
                self.station_now()
            };
            let running = self.driver.phase() == RunPhase::Running;
            if running && self.driver.phase_over(now) {
                return Ok(());
            }
            if due {
                self.poll_station(now)?;
                self.deliver_due()?;
            }
            if !running && self.driver.phase_over(now) {
                return Ok(());
            }
            let next = self.next_event();
            if next > until {
                self.now_us = until;
                return Ok(());
            }
            self.now_us = next;
        }
    }

    /// Runs to the end of the scenario.
    pub fn run(&mut self) -> anyhow::Result<()> {
        self.run_until(Duration::MAX)
    }

    /// A whole run: the world for `cfg`, run to the end, its reports written.
    pub fn simulate(cfg: &NetWorldConfig) -> anyhow::Result<NetWorldOutcome> {
        let mut world = Self::new(cfg)?;
        world.run()?;
        world.finish()
    }

    /// Ends the run now, as `gcs up` does: the ground station puts every vehicle in HOLD and
    /// waits (on virtual time, the vehicles and links running on) until each answered or the
    /// commander's bounded wait is over; then it writes the reports. `vehicles.json` also
    /// holds what only the world can see: each vehicle's own counters and each link's.
    pub fn finish(mut self) -> anyhow::Result<NetWorldOutcome> {
        let end = self.station_now();
        let finished = self.driver.finished(end);
        self.driver.begin_exit(end)?;
        self.run_until(Duration::MAX)?;
        let now = self.station_now();
        let mut sides = BTreeMap::new();
        let mut links = BTreeMap::new();
        for v in &self.vehicles {
            let id = v.node_cfg.system_id;
            let side = v
                .node
                .as_ref()
                .map_or(VehicleSide::default(), |n| VehicleSide {
                    setpoints: n.setpoints(),
                    early: n.early(),
                    drops: n.drops(),
                    commands: n.commands(),
                    params: n.params(),
                    ..VehicleSide::default()
                });
            let parser = v.rx_parser.stats();
            sides.insert(id, VehicleSide { parser, ..side });
            links.insert(
                id,
                LinkReport {
                    down: v.down.stats(),
                    down_pending: v.down.len() as u64,
                    up: v.up.stats(),
                    up_pending: v.up.len() as u64,
                },
            );
        }
        let mut extra = serde_json::Map::new();
        extra.insert(
            "vehicle_side".into(),
            json!(sides
                .iter()
                .map(|(id, s)| (
                    id.to_string(),
                    json!({
                        "frames_ok": s.parser.frames_ok,
                        "bad_crc": s.parser.bad_crc,
                        "unknown_msgid": s.parser.unknown_msgid,
                        "bytes_discarded": s.parser.bytes_discarded,
                        "setpoints": s.setpoints,
                        "early": s.early,
                        "drops": s.drops,
                        "commands": s.commands,
                        "params": s.params,
                    })
                ))
                .collect::<serde_json::Map<_, _>>()),
        );
        let stats_obj = |s: &FaultStats, pending: u64| {
            let mut m: serde_json::Map<String, serde_json::Value> = s
                .fields()
                .iter()
                .map(|(k, v)| (k.to_string(), json!(v)))
                .collect();
            m.insert("pending".into(), json!(pending));
            serde_json::Value::Object(m)
        };
        extra.insert(
            "links".into(),
            json!(links
                .iter()
                .map(|(id, l)| (
                    id.to_string(),
                    json!({
                        "down": stats_obj(&l.down, l.down_pending),
                        "up": stats_obj(&l.up, l.up_pending),
                    })
                ))
                .collect::<serde_json::Map<_, _>>()),
        );
        let stats = Self::link_stats(&self.vehicles);
        let interrupted = !finished;
        let net = self.driver.finish(now, &stats, extra, interrupted)?;
        Ok(NetWorldOutcome {
            net,
            vehicles: sides,
            links,
        })
    }
}
