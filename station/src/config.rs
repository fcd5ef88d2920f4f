//! Scenario configuration: the TOML files in `configs/` deserialize into [`ScenarioFile`]
//! (every field documented with its unit and default, unknown keys refused), which
//! [`ScenarioFile::validate`] turns once into the checked [`Scenario`] that everything else
//! uses. Errors name the file, the field and what would be valid.
//!
//! Every number has a range (in its doc below, and the table in README.md, "Configuration
//! ranges"), chosen generous for rover simulations and such that no run overflows, allocates
//! without bound or goes non-finite: at most [`MAX_STEPS`] steps and [`MAX_ROBOT_STEPS`]
//! robot-steps (the trace of every robot is kept in memory), a delay of at most [`MAX_DELAY`]
//! and never longer than the run.

use crate::formation::{FormationSchedule, OffsetChange};
use crate::predictor::PredictorKind;
use link_emu::spec::LinkSpec;
use nalgebra::{Vector2, Vector4};
use proto::autopilot::Autopilot;
use proto::rover::Home;
use serde::Deserialize;
use std::path::Path;
use vehicle_sim::bounds::{self, Range};
use vehicle_sim::ControllerKind;
use vehicle_sim::{Disturbance, NominalParams, PlantParams, StaGains, State, VehicleConfig};

pub use crate::reference::Reference;
pub use crate::schema::*;

/// Scenarios with more followers than this are simulated by the streamed fleet simulator
/// (`gcs::fleetsim`), whose robot-step limit is [`MAX_STREAMED_ROBOT_STEPS`].
pub const STREAMED_ABOVE: usize = 10;

/// The paper scenario, as shipped in `configs/paper.toml`; compiled in so that the main job
/// runs without any file.
pub const PAPER_TOML: &str = include_str!("../../configs/paper.toml");

/// Why a configuration was refused: the same error as a vehicle file's, with the scenario
/// file's path and the dotted field, e.g. `followers[1].formation[0].at`.
pub type ConfigError = vehicle_sim::FileError;

/// A scenario file as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    /// Name shown in outputs.
    pub name: String,
    /// Predictor the networked run uses (default `robust`; `kinematic` with an external
    /// leader).
    #[serde(default)]
    pub predictor: Option<PredictorKind>,
    /// Geodetic home of the local frame (x north, y east) for every vehicle's
    /// GLOBAL_POSITION_INT and HOME_POSITION: `[lat, lon]` or `[lat, lon, alt]`, degrees
    /// (WGS84) and metres above mean sea level; latitude in [-90, 90], longitude in
    /// [-180, 180], altitude in [-1000, 10000] (default 584). Default ArduPilot SITL's home
    /// (-35.363261, 149.165230, 584). `gcs up` passes it to its vehicles as `--home`.
    #[serde(default)]
    pub home: Option<Vec<f64>>,
    /// Time stepping.
    #[serde(default)]
    pub time: TimeConfig,
    /// The delayed link.
    #[serde(default)]
    pub link: LinkConfig,
    /// True plant parameters shared by every robot.
    #[serde(default)]
    pub plant: PlantParams,
    /// Controller parameters shared by every robot.
    #[serde(default)]
    pub controller: ControllerConfig,
    /// Summary metric windows.
    #[serde(default)]
    pub metrics: MetricsConfig,
    /// The leader.
    pub leader: LeaderConfig,
    /// The followers (1 to 253, as their system ids are). Either these or `[fleet]`.
    #[serde(default)]
    pub followers: Vec<FollowerConfig>,
    /// A generated fleet instead of `[[followers]]`: count, spacing and shapes over time
    /// (station/src/shapes.rs).
    #[serde(default)]
    pub fleet: Option<crate::shapes::FleetConfig>,
    /// The predictors `gcs simulate` compares when `--predictor` is not given (default all
    /// five).
    #[serde(default)]
    pub predictors: Option<Vec<PredictorKind>>,
    /// A geofence about `home` (station/src/fence.rs): a polygon and a margin.
    #[serde(default)]
    pub fence: Option<crate::fence::FenceConfig>,
    /// Live separation thresholds (station/src/safety.rs): warn, and hold a pair.
    #[serde(default)]
    pub safety: Option<crate::safety::SafetyConfig>,
}

/// A robot, checked.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotSpec {
    /// MAVLink system id.
    pub system_id: u8,
    /// Plant, controller, disturbance and initial state.
    pub vehicle: VehicleConfig,
}

/// A follower, checked.
#[derive(Debug, Clone, PartialEq)]
pub struct FollowerSpec {
    /// The robot.
    pub robot: RobotSpec,
    /// Its offsets over time.
    pub schedule: FormationSchedule,
    /// Its link's options (the scenario's `[link]` ones unless it has its own), checked.
    pub link: LinkSpec,
    /// The autopilot it runs (a generated fleet's are all `formation`).
    pub autopilot: Autopilot,
    /// A `px4` follower's position is led by its braking distance.
    pub px4_lead: bool,
}

/// Metric windows, checked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricWindows {
    /// Start of every metric [s].
    pub from: f64,
    /// Formation switch [s].
    pub switch: f64,
    /// Start of the after-switch metric [s].
    pub after_switch_from: f64,
}

/// A validated scenario: everything a run needs, all values checked.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// Name shown in outputs.
    pub name: String,
    /// Predictor for networked runs.
    pub predictor: PredictorKind,
    /// Step dt [s].
    pub dt: f64,
    /// Number of steps, `T / dt`.
    pub steps: usize,
    /// Delay r [s].
    pub delay: f64,
    /// Delay in steps, N = r / dt.
    pub delay_steps: usize,
    /// The horizon is measured per follower (`link.delay = "measured"`, [`crate::delay`]).
    pub measured_delay: bool,
    /// The leader.
    pub leader: RobotSpec,
    /// The leader's reference.
    pub reference: Reference,
    /// The followers.
    pub followers: Vec<FollowerSpec>,
    /// Metric windows.
    pub metrics: MetricWindows,
    /// The scenario-wide link options of `[link]`, checked.
    pub link: LinkSpec,
    /// Geodetic home of the local frame, for the vehicles' map position.
    pub home: Home,
    /// The predictors `gcs simulate` compares by default (the file's `predictors`, else all).
    pub simulate_predictors: Vec<PredictorKind>,
    /// Why this scenario cannot go on the wire (its followers have no system ids), if so.
    pub unwired: Option<String>,
    /// The leader is an external vehicle (`[leader] external = true`), if so.
    pub external: Option<ExternalLeader>,
    /// The geofence (`[fence]`), if any.
    pub fence: Option<crate::fence::Fence>,
    /// The separation thresholds (`[safety]`), if any.
    pub safety: Option<crate::safety::Safety>,
    /// An external leader's mission (`[leader] mission`), read and checked, if any.
    pub leader_mission: Option<LeaderMission>,
}

/// An external leader's mission, checked: uploaded to it, then it is put in AUTO and armed.
#[derive(Debug, Clone, PartialEq)]
pub struct LeaderMission {
    /// Its waypoints.
    pub mission: crate::plan::Mission,
    /// Its speed [m/s].
    pub speed: f64,
}

impl Scenario {
    /// The paper scenario compiled into the binary.
    pub fn paper() -> Self {
        Scenario::from_toml_str(PAPER_TOML, Path::new("configs/paper.toml"))
            .expect("the embedded paper scenario is valid")
    }

    /// Reads and validates a scenario file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Parses and validates TOML text; `path` is only used in error messages.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let file: ScenarioFile = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        file.validate(path)
    }

    /// Every robot, the leader first, then the followers in scenario order.
    pub fn robots(&self) -> impl Iterator<Item = &RobotSpec> {
        std::iter::once(&self.leader).chain(self.followers.iter().map(|f| &f.robot))
    }

    /// Refuses a scenario whose followers have no MAVLink system ids (`gcs up`, `gcs run`,
    /// `gcs simulate --network`), naming the file and the field.
    pub fn check_wire(&self) -> anyhow::Result<()> {
        match &self.unwired {
            Some(why) => anyhow::bail!("{why}"),
            None => Ok(()),
        }
    }

    /// Refuses predictor `kind` for this scenario when it needs what the leader does not send
    /// (an external leader sends only its states; [`check_predictor`]).
    pub fn check_predictor(&self, kind: PredictorKind) -> anyhow::Result<()> {
        if self.external.is_some() {
            check_predictor(kind).map_err(|m| anyhow::anyhow!("scenario `{}`: {m}", self.name))?;
        }
        Ok(())
    }

    /// Refuses a run on virtual time without frames (`gcs simulate` without `--network`): an
    /// external leader is a vehicle of its own that such a run cannot have.
    pub fn check_simulated(&self) -> anyhow::Result<()> {
        if self.external.is_some() {
            anyhow::bail!(
                "scenario `{}` has an external leader (`[leader] external = true`): there is no \
                 leader to simulate without one; run `gcs simulate --network` (a foreign leader \
                 on a circle stands in for it) or `gcs up`/`gcs run` with the real vehicle",
                self.name
            );
        }
        Ok(())
    }

    /// The leader's zeta at t = 0.
    pub fn leader_zeta0(&self) -> Vector4<f64> {
        self.leader
            .vehicle
            .initial
            .zeta(self.leader.vehicle.plant.hand)
    }
}

struct Checker<'a> {
    path: &'a Path,
}

impl Checker<'_> {
    fn err(&self, field: impl Into<String>, message: impl Into<String>) -> ConfigError {
        ConfigError::Invalid {
            path: self.path.to_path_buf(),
            field: field.into(),
            message: message.into(),
        }
    }

    fn positive(&self, field: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.err(field, format!("must be a finite number > 0, got {v}")))
        }
    }

    fn non_negative(&self, field: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() && v >= 0.0 {
            Ok(v)
        } else {
            Err(self.err(field, format!("must be a finite number >= 0, got {v}")))
        }
    }

    /// A mission's speed [m/s], in (0, 100].
    fn mission_speed(&self, field: &str, v: f64) -> Result<f64, ConfigError> {
        let hi = crate::reference::LINE_SPEED.hi;
        if v > 0.0 && v <= hi {
            Ok(v)
        } else {
            Err(self.err(field, format!("must be in (0, {hi}] m/s, got {v}")))
        }
    }

    /// The mission file `file` (relative to the scenario file's folder) named by `field`,
    /// read and checked: an error in it names that file and where in it.
    fn mission(
        &self,
        field: &str,
        file: &str,
        home: &Home,
    ) -> Result<crate::plan::Mission, ConfigError> {
        let at = self.path.parent().unwrap_or(Path::new("")).join(file);
        crate::plan::load(&at, home).map_err(|e| match e {
            crate::plan::LoadError::Read(io) => self.err(
                field,
                format!("cannot read the mission file {}: {io}", at.display()),
            ),
            crate::plan::LoadError::Plan(p) => ConfigError::Invalid {
                path: at.clone(),
                field: p.at,
                message: format!(
                    "{} (the mission of {} `{field}`)",
                    p.message,
                    self.path.display()
                ),
            },
        })
    }

    fn ranged(&self, field: &str, v: f64, range: Range) -> Result<f64, ConfigError> {
        range.check(v).map_err(|m| self.err(field, m))
    }

    fn all_ranged(&self, field: &str, vs: &[f64], range: Range) -> Result<(), ConfigError> {
        for (i, v) in vs.iter().enumerate() {
            self.ranged(&format!("{field}[{i}]"), *v, range)?;
        }
        Ok(())
    }

    /// `value / step` as a whole number of steps, or an error.
    fn whole_steps(&self, field: &str, value: f64, step: f64) -> Result<usize, ConfigError> {
        let n = value / step;
        let rounded = n.round();
        if (n - rounded).abs() > 1e-6 * rounded.max(1.0) {
            return Err(self.err(
                field,
                format!("must be a whole number of steps of {step} s, got {value} s = {n} steps"),
            ));
        }
        Ok(rounded as usize)
    }

    /// Checks link-emulator options under `table` (`link`, `followers[1].link`).
    fn link_spec(&self, table: &str, spec: &LinkSpec) -> Result<(), ConfigError> {
        if spec.delay_down.is_some() {
            return Err(self.err(
                format!("{table}.delay-down"),
                "the downlink delay of a scenario is `link.delay` (r)",
            ));
        }
        spec.resolve()
            .map(|_| ())
            .map_err(|e| self.err(format!("{table}.{}", e.field), e.error.to_string()))
    }

    fn disturbance(&self, field: &str, d: &DisturbanceConfig) -> Result<Disturbance, ConfigError> {
        let out = match d {
            DisturbanceConfig::Zero => Disturbance::Zero,
            DisturbanceConfig::Constant { force, torque } => Disturbance::Constant {
                force: *force,
                torque: *torque,
            },
            DisturbanceConfig::Paper { index } if *index <= bounds::PAPER_INDEX_MAX => {
                Disturbance::paper(*index)
            }
            DisturbanceConfig::Paper { index } => {
                return Err(self.err(
                    format!("{field}.index"),
                    format!(
                        "must be 0..={} (the robots of the paper scenario), got {index}",
                        bounds::PAPER_INDEX_MAX
                    ),
                ))
            }
            DisturbanceConfig::Sinusoids { force, torque } => Disturbance::Sinusoids {
                force: force.clone(),
                torque: torque.clone(),
            },
        };
        out.check()
            .map_err(|(sub, m)| self.err(format!("{field}{sub}"), m))?;
        Ok(out)
    }

    fn schedule(
        &self,
        field: &str,
        entries: &[OffsetConfig],
    ) -> Result<FormationSchedule, ConfigError> {
        if entries.is_empty() {
            return Err(self.err(
                field,
                "needs at least one offset, e.g. [{ at = 0.0, offset = [-0.5, 0.5] }]",
            ));
        }
        if entries.len() > MAX_OFFSETS {
            return Err(self.err(
                field,
                format!("at most {MAX_OFFSETS} offsets, got {}", entries.len()),
            ));
        }
        let mut changes = Vec::with_capacity(entries.len());
        let mut busy_until = f64::NEG_INFINITY;
        for (i, e) in entries.iter().enumerate() {
            let f = format!("{field}[{i}]");
            let at = crate::shapes::check_at(&format!("{f}.at"), i, e.at, busy_until, "offset")
                .map_err(|e| self.err(e.field, e.message))?;
            self.all_ranged(&format!("{f}.offset"), &e.offset, bounds::POSITION)?;
            let transition = self.ranged(&format!("{f}.transition"), e.transition, TIME)?;
            busy_until = at + transition;
            changes.push(OffsetChange {
                at,
                offset: Vector2::new(e.offset[0], e.offset[1]),
                transition,
            });
        }
        Ok(FormationSchedule::new(changes))
    }
}

/// What every robot of a scenario shares: the true plant and the controller, checked.
struct SharedRobot {
    plant: PlantParams,
    nominal: NominalParams,
    lambda: [f64; 2],
    gains: StaGains,
    controller: ControllerKind,
    follow_gain: f64,
}

impl SharedRobot {
    /// One robot's vehicle from the shared parameters and its own initial state and
    /// disturbance; `field` is the robot's section (`leader`, `followers[1]`).
    fn vehicle(
        &self,
        c: &Checker<'_>,
        field: &str,
        initial: &[f64; 5],
        d: &DisturbanceConfig,
    ) -> Result<VehicleConfig, ConfigError> {
        for (i, (v, range)) in initial.iter().zip(bounds::INITIAL).enumerate() {
            c.ranged(&format!("{field}.initial[{i}]"), *v, range)?;
        }
        Ok(VehicleConfig {
            plant: self.plant,
            nominal: self.nominal,
            lambda: self.lambda,
            gains: self.gains,
            controller: self.controller,
            follow_gain: self.follow_gain,
            disturbance: c.disturbance(&format!("{field}.disturbance"), d)?,
            initial: State::from_array(*initial),
        })
    }
}

impl ScenarioFile {
    /// Checks every field once and builds the [`Scenario`]; `path` names the file in errors.
    pub fn validate(&self, path: &Path) -> Result<Scenario, ConfigError> {
        let c = Checker { path };
        let (dt, steps) = self.check_time(&c)?;
        let (delay, delay_steps) = self.check_link(&c, dt, steps)?;
        let shared = self.check_shared_robot(&c)?;
        let home = self.check_home(&c)?;
        let mut leader = self.check_leader(&c, &shared)?;
        let reference = self.check_reference(&c, &home)?;
        let (mut followers, unwired) = match &self.fleet {
            None => (self.check_followers(&c, &shared, leader.system_id)?, None),
            Some(fleet) => self.check_fleet(&c, &shared, fleet, leader.system_id)?,
        };
        if let Some(kind) = self.leader.controller {
            leader.vehicle.controller = kind;
        }
        // A generated fleet has no `[[followers]]` entries: its robots keep `controller.kind`.
        for (f, file) in followers.iter_mut().zip(&self.followers) {
            if let Some(kind) = file.controller {
                f.robot.vehicle.controller = kind;
            }
        }
        let metrics = self.check_metrics(&c)?;
        let external = self.check_external(&c)?;
        let predictor = match (self.predictor, external) {
            (Some(p), _) => p,
            (None, Some(_)) => PredictorKind::Kinematic,
            (None, None) => PredictorKind::Robust,
        };
        if external.is_some() {
            check_predictor(predictor).map_err(|m| c.err("predictor", m))?;
            for (i, p) in self.predictors.iter().flatten().enumerate() {
                check_predictor(*p).map_err(|m| c.err(format!("predictors[{i}]"), m))?;
            }
        }
        let leader_mission = self.check_leader_mission(&c, &home)?;
        let fence = match &self.fence {
            None => None,
            Some(f) => Some(f.check(&home).map_err(|(field, m)| c.err(field, m))?),
        };
        let safety = match &self.safety {
            None => None,
            Some(s) => Some(s.check().map_err(|(field, m)| c.err(field, m))?),
        };
        Ok(Scenario {
            name: self.name.clone(),
            predictor,
            dt,
            steps,
            delay,
            delay_steps,
            measured_delay: self.link.measured,
            leader,
            reference,
            followers,
            metrics,
            link: self.link.emulator.clone(),
            home,
            simulate_predictors: match &self.predictors {
                None if external.is_some() => vec![
                    PredictorKind::None,
                    PredictorKind::Kinematic,
                    PredictorKind::RobustKinematic,
                ],
                None => PredictorKind::ALL.to_vec(),
                Some(list) if list.is_empty() => {
                    return Err(c.err("predictors", "needs at least one predictor"))
                }
                Some(list) => list.clone(),
            },
            unwired,
            external,
            fence,
            safety,
            leader_mission,
        })
    }

    /// `[leader] mission`: an external leader's mission file, read now (before anything is
    /// sent anywhere) and its speed.
    fn check_leader_mission(
        &self,
        c: &Checker<'_>,
        home: &Home,
    ) -> Result<Option<LeaderMission>, ConfigError> {
        let Some(m) = &self.leader.mission else {
            return Ok(None);
        };
        if !self.leader.external {
            return Err(c.err(
                "leader.mission",
                "only an external leader (`external = true`) has a mission uploaded to it; our \
                 own leader follows one as `reference = { kind = \"mission\", file = ..., \
                 speed = ... }`",
            ));
        }
        let speed = c.mission_speed("leader.mission.speed", m.speed)?;
        let mission = c.mission("leader.mission.file", &m.file, home)?;
        Ok(Some(LeaderMission { mission, speed }))
    }

    /// `[leader] external` and `position`, and the reference they exclude.
    fn check_external(&self, c: &Checker<'_>) -> Result<Option<ExternalLeader>, ConfigError> {
        let l = &self.leader;
        if !l.external {
            if l.position.is_some() {
                return Err(c.err(
                    "leader.position",
                    "only an external leader (`external = true`) has a position source",
                ));
            }
            return Ok(None);
        }
        if l.reference.is_some() {
            return Err(c.err(
                "leader.reference",
                "an external leader drives itself: remove the reference (or `external = true`)",
            ));
        }
        Ok(Some(ExternalLeader {
            position: l.position.unwrap_or_default(),
        }))
    }

    /// Followers in the scenario: `[[followers]]` or the fleet's count.
    fn follower_count(&self) -> usize {
        self.fleet
            .as_ref()
            .map_or(self.followers.len(), |f| f.count)
    }

    /// `[fleet]`: the generated followers, their system ids (leader's + 1 ...) when there are
    /// enough, else none and the reason the scenario cannot go on the wire.
    fn check_fleet(
        &self,
        c: &Checker<'_>,
        shared: &SharedRobot,
        fleet: &crate::shapes::FleetConfig,
        leader_id: u8,
    ) -> Result<(Vec<FollowerSpec>, Option<String>), ConfigError> {
        if !self.followers.is_empty() {
            return Err(c.err(
                "followers",
                "give either [[followers]] or [fleet], not both",
            ));
        }
        let generated = fleet
            .generate(&self.leader.initial)
            .map_err(|e| c.err(e.field, e.message))?;
        let ids = crate::shapes::assign_ids(leader_id, generated.len());
        let unwired = ids.is_none().then(|| {
            format!(
                "{}: field `fleet.count`: {} followers cannot each have a MAVLink system id \
                 (1..=254 less the leader's {leader_id}: at most 253 followers); `gcs up`, \
                 `gcs run` and `gcs simulate --network` need one per vehicle, `gcs simulate` \
                 runs up to {} followers without",
                c.path.display(),
                generated.len(),
                crate::shapes::MAX_FLEET
            )
        });
        let mut followers = Vec::with_capacity(generated.len());
        for (i, g) in generated.into_iter().enumerate() {
            let field = format!("fleet (follower {})", i + 1);
            followers.push(FollowerSpec {
                robot: RobotSpec {
                    system_id: ids.as_ref().map_or(NO_SYSTEM_ID, |ids| ids[i]),
                    vehicle: shared.vehicle(c, &field, &g.initial, &g.disturbance)?,
                },
                schedule: g.schedule,
                link: self.link.emulator.clone(),
                autopilot: Autopilot::Formation,
                px4_lead: true,
            });
        }
        Ok((followers, unwired))
    }

    /// `[time]`: the step dt [s] and the run's length in steps.
    fn check_time(&self, c: &Checker<'_>) -> Result<(f64, usize), ConfigError> {
        let dt = c.ranged("time.step", self.time.step, STEP)?;
        let duration = c.positive("time.duration", self.time.duration)?;
        if duration > MAX_DURATION {
            return Err(c.err(
                "time.duration",
                format!("must be in (0, {MAX_DURATION}] s, got {duration}"),
            ));
        }
        let steps = c.whole_steps("time.duration", duration, dt)?;
        // A fleet's count beyond its own limit is refused by `fleet.count`, not here.
        let robots = 1 + self.follower_count().min(crate::shapes::MAX_FLEET);
        let robot_steps = if self.follower_count() > STREAMED_ABOVE {
            MAX_STREAMED_ROBOT_STEPS
        } else {
            MAX_ROBOT_STEPS
        };
        if steps > MAX_STEPS || steps.saturating_mul(robots) > robot_steps {
            return Err(c.err(
                "time.duration",
                format!(
                    "at most {MAX_STEPS} steps and {robot_steps} steps times robots, got \
                     {duration} s / {dt} s = {steps} steps for {robots} robots; use a longer \
                     time.step or a shorter run"
                ),
            ));
        }
        Ok((dt, steps))
    }

    /// `[link]`: the delay r [s] and in steps of `dt`, and the emulator's options.
    fn check_link(
        &self,
        c: &Checker<'_>,
        dt: f64,
        steps: usize,
    ) -> Result<(f64, usize), ConfigError> {
        let delay = c.non_negative("link.delay", self.link.delay)?;
        if delay > MAX_DELAY {
            return Err(c.err(
                "link.delay",
                format!("must be in [0, {MAX_DELAY}] s, got {delay}"),
            ));
        }
        let delay_steps = c.whole_steps("link.delay", delay, dt)?;
        if delay_steps > steps {
            return Err(c.err(
                "link.delay",
                format!(
                    "must be at most the run's duration {} s, got {delay}",
                    self.time.duration
                ),
            ));
        }
        c.link_spec("link", &self.link.emulator)?;
        Ok((delay, delay_steps))
    }

    /// `[plant]` and `[controller]`, which every robot shares.
    fn check_shared_robot(&self, c: &Checker<'_>) -> Result<SharedRobot, ConfigError> {
        let plant = PlantParams {
            mass: c.ranged("plant.mass", self.plant.mass, bounds::MASS)?,
            inertia: c.ranged("plant.inertia", self.plant.inertia, bounds::INERTIA)?,
            hand: c.ranged("plant.hand", self.plant.hand, bounds::HAND)?,
        };
        let ctl = &self.controller;
        let nominal = NominalParams {
            mass: c.ranged("controller.mass", ctl.mass, bounds::MASS)?,
            inertia: c.ranged("controller.inertia", ctl.inertia, bounds::INERTIA)?,
            hand: plant.hand,
        };
        c.all_ranged("controller.lambda", &ctl.lambda, bounds::GAIN)?;
        c.all_ranged("controller.k1", &ctl.k1, bounds::GAIN)?;
        c.all_ranged("controller.k2", &ctl.k2, bounds::GAIN)?;
        let follow_gain = c.ranged("controller.foll_pos_p", ctl.foll_pos_p, bounds::FOLLOW_GAIN)?;
        let gains = StaGains {
            k1: ctl.k1,
            k2: ctl.k2,
        };
        Ok(SharedRobot {
            plant,
            nominal,
            lambda: ctl.lambda,
            gains,
            controller: ctl.kind,
            follow_gain,
        })
    }

    /// `[leader.reference]`.
    fn check_reference(&self, c: &Checker<'_>, home: &Home) -> Result<Reference, ConfigError> {
        let Some(reference) = &self.leader.reference else {
            if self.leader.external {
                // Never followed: an external leader is not commanded.
                return Ok(Reference::Hold(Vector2::new(
                    self.leader.initial[0],
                    self.leader.initial[1],
                )));
            }
            return Err(c.err(
                "leader.reference",
                "missing: the leader needs a reference, e.g. { kind = \"circle\", radius = 1.0, \
                 rate = 0.2 }, unless it is an external vehicle (`external = true`)",
            ));
        };
        let reference = match reference {
            ReferenceConfig::Circle {
                radius,
                rate,
                speed,
                centre,
            } => {
                let radius = c.ranged("leader.reference.radius", *radius, RADIUS)?;
                let rate = match (rate, speed) {
                    (Some(w), None) => c.ranged("leader.reference.rate", *w, REFERENCE_RATE)?,
                    (None, Some(v)) => {
                        let v =
                            c.ranged("leader.reference.speed", *v, crate::reference::CIRCLE_SPEED)?;
                        REFERENCE_RATE.check(v / radius).map_err(|m| {
                            c.err(
                                "leader.reference.speed",
                                format!("speed / radius {m} (radius {radius} m)"),
                            )
                        })?
                    }
                    (Some(_), Some(_)) | (None, None) => {
                        return Err(c.err(
                            "leader.reference",
                            "a circle takes exactly one of `rate` [rad/s] and `speed` [m/s]",
                        ))
                    }
                };
                let centre = match centre {
                    Some(p) => {
                        c.all_ranged("leader.reference.centre", p, bounds::POSITION)?;
                        Vector2::new(p[0], p[1])
                    }
                    None => Vector2::new(0.0, radius),
                };
                Reference::Circle(crate::reference::Circle {
                    radius,
                    rate,
                    centre,
                })
            }
            ReferenceConfig::Hold { position } => {
                c.all_ranged("leader.reference.position", position, bounds::POSITION)?;
                Reference::Hold(Vector2::new(position[0], position[1]))
            }
            ReferenceConfig::Line { speed, heading } => {
                let speed = c.ranged(
                    "leader.reference.speed",
                    *speed,
                    crate::reference::LINE_SPEED,
                )?;
                let heading = c.ranged(
                    "leader.reference.heading",
                    *heading,
                    crate::reference::HEADING,
                )?;
                Reference::Line(Vector2::new(heading.cos(), heading.sin()) * speed)
            }
            ReferenceConfig::FigureEight { size, rate } => Reference::FigureEight {
                size: c.ranged("leader.reference.size", *size, RADIUS)?,
                rate: c.ranged("leader.reference.rate", *rate, REFERENCE_RATE)?,
            },
            ReferenceConfig::Waypoints {
                points,
                speed,
                repeat,
            } => Reference::Waypoints(
                crate::reference::WaypointPath::new(points, *speed, *repeat)
                    .map_err(|(field, m)| c.err(format!("leader.reference.{field}"), m))?,
            ),
            ReferenceConfig::Mission { file, speed } => {
                let speed = c.mission_speed("leader.reference.speed", *speed)?;
                let mission = c.mission("leader.reference.file", file, home)?;
                // From where the leader starts, as a rover in AUTO drives to its first
                // waypoint from wherever it stands.
                let start = [self.leader.initial[0], self.leader.initial[1]];
                let points: Vec<[f64; 2]> = std::iter::once(start)
                    .chain(mission.local_points())
                    .collect();
                Reference::Waypoints(
                    crate::reference::WaypointPath::new(&points, speed, false).map_err(
                        |(_, m)| {
                            c.err(
                                "leader.reference.file",
                                format!(
                                    "{}: {m} (the leader's initial position and the mission's \
                                     waypoints)",
                                    mission.path.display()
                                ),
                            )
                        },
                    )?,
                )
            }
        };
        Ok(reference)
    }

    /// `[leader]`: its vehicle and system id.
    fn check_leader(
        &self,
        c: &Checker<'_>,
        shared: &SharedRobot,
    ) -> Result<RobotSpec, ConfigError> {
        let leader = RobotSpec {
            system_id: self.leader.system_id,
            vehicle: shared.vehicle(c, "leader", &self.leader.initial, &self.leader.disturbance)?,
        };
        if leader.system_id == 0 || leader.system_id == GCS_ID {
            return Err(c.err(
                "leader.system_id",
                format!(
                    "must be 1..=254 (0 is the broadcast id, {GCS_ID} the ground station's), got {}",
                    leader.system_id
                ),
            ));
        }
        Ok(leader)
    }

    /// `[[followers]]`: each one's system id (unique, the leader's included), vehicle and
    /// formation schedule.
    fn check_followers(
        &self,
        c: &Checker<'_>,
        shared: &SharedRobot,
        leader_id: u8,
    ) -> Result<Vec<FollowerSpec>, ConfigError> {
        if self.followers.is_empty() {
            return Err(c.err(
                "followers",
                "needs at least one [[followers]] entry, or a [fleet] table",
            ));
        }
        let mut ids = vec![leader_id];
        let mut followers = Vec::with_capacity(self.followers.len());
        for (i, f) in self.followers.iter().enumerate() {
            let field = format!("followers[{i}]");
            let system_id = Self::follower_id(c, &field, i, f.system_id, &ids)?;
            ids.push(system_id);
            followers.push(FollowerSpec {
                robot: RobotSpec {
                    system_id,
                    vehicle: shared.vehicle(c, &field, &f.initial, &f.disturbance)?,
                },
                schedule: c.schedule(&format!("{field}.formation"), &f.formation)?,
                link: match &f.link {
                    Some(spec) => {
                        c.link_spec(&format!("{field}.link"), spec)?;
                        spec.clone()
                    }
                    None => self.link.emulator.clone(),
                },
                autopilot: f.autopilot,
                px4_lead: f.px4_lead,
            });
        }
        Ok(followers)
    }

    /// Follower `index`'s system id: as given or 2 + index, never 0 nor one in `taken`.
    fn follower_id(
        c: &Checker<'_>,
        field: &str,
        index: usize,
        given: Option<u8>,
        taken: &[u8],
    ) -> Result<u8, ConfigError> {
        let default_id = 2 + index;
        let system_id = match given {
            Some(id) => id,
            None if default_id < GCS_ID as usize => default_id as u8,
            None => {
                return Err(c.err(
                    format!("{field}.system_id"),
                    format!("must be set: the default 2 + index is over {}", GCS_ID - 1),
                ))
            }
        };
        if system_id == 0 || system_id == GCS_ID || taken.contains(&system_id) {
            return Err(c.err(
                format!("{field}.system_id"),
                format!(
                    "must be 1..=254 (0 is the broadcast id, {GCS_ID} the ground station's) and \
                     unique across robots, got {system_id} (taken: {taken:?})"
                ),
            ));
        }
        Ok(system_id)
    }

    /// `[metrics]`: the windows, in order.
    fn check_metrics(&self, c: &Checker<'_>) -> Result<MetricWindows, ConfigError> {
        let m = &self.metrics;
        let metrics = MetricWindows {
            from: c.ranged("metrics.from", m.from, TIME)?,
            switch: c.ranged("metrics.switch", m.switch, TIME)?,
            after_switch_from: c.ranged("metrics.after_switch_from", m.after_switch_from, TIME)?,
        };
        if !(metrics.from <= metrics.switch && metrics.switch <= metrics.after_switch_from) {
            return Err(c.err(
                "metrics",
                "must satisfy from <= switch <= after_switch_from",
            ));
        }
        Ok(metrics)
    }

    /// `home`: the default (ArduPilot SITL's) when absent.
    fn check_home(&self, c: &Checker<'_>) -> Result<Home, ConfigError> {
        match &self.home {
            None => Ok(Home::SITL),
            Some(v) => Home::from_slice(v)
                .map_err(|e| c.err("home", format!("{e}; write [lat, lon] or [lat, lon, alt]"))),
        }
    }
}

/// Refuses a predictor that needs more than an external vehicle sends: `standard` and
/// `robust` integrate the leader's input Omega, which only our vehicles report. `none`,
/// `kinematic` and `robust-kinematic` need only its states.
pub fn check_predictor(kind: crate::PredictorKind) -> Result<(), String> {
    use crate::PredictorKind as K;
    match kind {
        K::None | K::Kinematic | K::RobustKinematic => Ok(()),
        K::Standard | K::Robust => Err(format!(
            "predictor `{kind}` needs the leader's input Omega, which an external leader does \
             not send; with `[leader] external = true` use kinematic, robust-kinematic or none"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with(replace: &str, by: &str) -> Result<Scenario, ConfigError> {
        assert!(
            PAPER_TOML.contains(replace),
            "test fixture: `{replace}` not in paper.toml"
        );
        let text = PAPER_TOML.replacen(replace, by, 1);
        Scenario::from_toml_str(&text, Path::new("test.toml"))
    }

    fn message(r: Result<Scenario, ConfigError>) -> String {
        format!("{}", r.expect_err("config should be refused"))
    }

    #[test]
    fn home_defaults_to_sitl_and_is_checked() {
        assert_eq!(Scenario::paper().home, Home::SITL);
        let name = "name = \"paper\"";
        let s = with(name, &format!("{name}\nhome = [47.397742, 8.545594, 488]")).unwrap();
        assert_eq!(s.home, Home::new(47.397742, 8.545594, 488.0).unwrap());
        let s = with(name, &format!("{name}\nhome = [47.5, 8.5]")).unwrap();
        assert_eq!((s.home.lat(), s.home.alt()), (47.5, Home::SITL.alt()));
        for (bad, says) in [
            ("[-90.5, 0]", "latitude -90.5"),
            ("[0, 181]", "longitude 181"),
            ("[0, 0, -5000]", "altitude -5000"),
            ("[1]", "[lat, lon]"),
        ] {
            let m = message(with(name, &format!("{name}\nhome = {bad}")));
            assert!(
                m.contains("test.toml") && m.contains("field `home`") && m.contains(says),
                "{bad}: {m}"
            );
        }
    }

    #[test]
    fn paper_config_encodes_the_scenario() {
        let s = Scenario::paper();
        assert_eq!((s.dt, s.steps, s.delay_steps), (0.001, 30000, 400));
        assert_eq!(
            s.leader.vehicle.plant,
            PlantParams {
                mass: 0.2,
                inertia: 6.89e-5,
                hand: 0.045
            }
        );
        assert_eq!(
            s.leader.vehicle.nominal,
            NominalParams {
                mass: 0.16,
                inertia: 1.2e-4,
                hand: 0.045
            }
        );
        assert_eq!(
            s.leader.vehicle.gains,
            StaGains {
                k1: [100.0; 2],
                k2: [100.0; 2]
            }
        );
        assert_eq!(s.leader.vehicle.lambda, [1.0, 1.0]);
        assert_eq!(
            s.reference,
            Reference::Circle(crate::reference::Circle::from_origin(1.0, 0.2))
        );
        assert_eq!(s.leader.vehicle.disturbance, Disturbance::paper(0));
        assert_eq!(s.leader.vehicle.initial, State::default());
        assert_eq!(s.followers.len(), 2);
        let f1 = &s.followers[0];
        assert_eq!(
            f1.robot.vehicle.initial,
            State::from_array([-1.0, 1.0, 0.0, 0.0, 0.3])
        );
        assert_eq!(f1.robot.vehicle.disturbance, Disturbance::paper(1));
        assert_eq!(f1.schedule.offset(14.9), Vector4::new(-0.5, 0.5, 0.0, 0.0));
        assert_eq!(f1.schedule.offset(15.0), Vector4::new(0.0, 0.6, 0.0, 0.0));
        let f2 = &s.followers[1];
        assert_eq!(
            f2.robot.vehicle.initial,
            State::from_array([-1.0, -1.0, 0.0, 0.0, -0.3])
        );
        assert_eq!(f2.robot.vehicle.disturbance, Disturbance::paper(2));
        assert_eq!(f2.schedule.offset(0.0), Vector4::new(-0.5, -0.5, 0.0, 0.0));
        assert_eq!(f2.schedule.offset(29.0), Vector4::new(0.0, -0.6, 0.0, 0.0));
        assert_eq!(
            s.metrics,
            MetricWindows {
                from: 2.0,
                switch: 15.0,
                after_switch_from: 17.0
            }
        );
        assert_eq!(s.predictor, PredictorKind::Robust);
    }

    #[test]
    fn unknown_key_is_refused_with_its_name() {
        let m = message(with("[plant]", "[plant]\nmas = 0.3"));
        assert!(m.contains("test.toml") && m.contains("mas"), "{m}");
    }

    #[test]
    fn link_options_use_the_emulators_vocabulary() {
        let s = with(
            "delay = 0.4",
            "delay = 0.4\nloss-down = 10\nseed = 3\nfaults-during-down = \"5-19\"",
        )
        .unwrap();
        assert_eq!(s.link.loss_down, Some(10.0));
        assert_eq!(s.followers[1].link, s.link, "followers inherit [link]");
        let own = with(
            "initial = [-1.0, -1.0, 0.0, 0.0, -0.3]",
            "initial = [-1.0, -1.0, 0.0, 0.0, -0.3]\nlink = { outage-down = [\"19-21\"] }",
        )
        .unwrap();
        assert_eq!(own.followers[1].link.outage_down, vec!["19-21".to_string()]);
        assert_eq!(own.followers[0].link, LinkSpec::default());
        let r = own.followers[1].link.resolve().unwrap();
        assert_eq!(r.faults_down.outages.len(), 1);
    }

    #[test]
    fn bad_values_name_their_field() {
        let cases = [
            ("step = 0.001", "step = 0.0", "time.step"),
            ("step = 0.001", "step = -0.001", "time.step"),
            ("delay = 0.4", "delay = 0.4005", "link.delay"),
            (
                "k1 = [100.0, 100.0]",
                "k1 = [100.0, 0.0]",
                "controller.k1[1]",
            ),
            (
                "k2 = [100.0, 100.0]",
                "k2 = [-1.0, 100.0]",
                "controller.k2[0]",
            ),
            ("mass = 0.2", "mass = nan", "plant.mass"),
            ("radius = 1.0", "radius = inf", "leader.reference.radius"),
            (
                "initial = [-1.0, 1.0, 0.0, 0.0, 0.3]",
                "initial = [-1.0, nan, 0.0, 0.0, 0.3]",
                "followers[0].initial[1]",
            ),
            (
                "delay = 0.4",
                "delay = 0.4\nloss-down = 130",
                "link.loss-down",
            ),
            (
                "delay = 0.4",
                "delay = 0.4\noutage-up = [\"3-2\"]",
                "link.outage-up",
            ),
            (
                "initial = [-1.0, 1.0, 0.0, 0.0, 0.3]",
                "initial = [-1.0, 1.0, 0.0, 0.0, 0.3]\nlink = { delay-down = 0.1 }",
                "followers[0].link.delay-down",
            ),
        ];
        for (from, to, field) in cases {
            let m = message(with(from, to));
            assert!(
                m.starts_with("test.toml: field `") && m.contains(&format!("`{field}`")),
                "{to}: {m}"
            );
        }
    }

    #[test]
    fn huge_and_odd_values_are_refused_with_their_range() {
        let cases = [
            ("delay = 0.4", "delay = 1e300", "link.delay", "[0, 60]"),
            ("delay = 0.4", "delay = 1e6", "link.delay", "[0, 60]"),
            ("delay = 0.4", "delay = 40.0", "link.delay", "duration"),
            ("duration = 30.0", "duration = 1e12", "time.duration", "3600"),
            ("duration = 30.0", "duration = 3600.0", "time.duration", "steps"),
            ("step = 0.001", "step = 1e-12", "time.step", "[1e-5, 0.1]"),
            ("step = 0.001", "step = 1.0", "time.step", "[1e-5, 0.1]"),
            (
                "offset = [0.0, 0.6]",
                "offset = [1e308, 0.6]",
                "followers[0].formation[1].offset[0]",
                "[-1e4, 1e4]",
            ),
            (
                "k1 = [100.0, 100.0]",
                "k1 = [1e308, 100.0]",
                "controller.k1[0]",
                "[1e-3, 1e4]",
            ),
            ("mass = 0.2", "mass = 1e300", "plant.mass", "[1e-3, 1e4]"),
            ("hand = 0.045", "hand = 1e-300", "plant.hand", "[1e-4, 10]"),
            (
                "radius = 1.0",
                "radius = 1e300",
                "leader.reference.radius",
                "[1e-3, 1e4]",
            ),
            (
                "initial = [0.0, 0.0, 0.0, 0.0, 0.0]",
                "initial = [0.0, 0.0, 1e300, 0.0, 0.0]",
                "leader.initial[2]",
                "[-1000, 1000]",
            ),
            (
                "disturbance = { kind = \"paper\", index = 1 }",
                "disturbance = { kind = \"paper\", index = 99 }",
                "followers[0].disturbance.index",
                "0..=2",
            ),
            (
                "disturbance = { kind = \"paper\", index = 1 }",
                "disturbance = { kind = \"constant\", force = 1e300, torque = 0.0 }",
                "followers[0].disturbance.force",
                "[-1e6, 1e6]",
            ),
            (
                "disturbance = { kind = \"paper\", index = 1 }",
                "disturbance = { kind = \"sinusoids\", force = [{ amplitude = 1.0, rate = 1e300 }] }",
                "followers[0].disturbance.force[0].rate",
                "[-1e4, 1e4]",
            ),
            ("at = 15.0", "at = 1e300", "followers[0].formation[1].at", "3600"),
            ("switch = 15.0", "switch = 1e300", "metrics.switch", "3600"),
            ("system_id = 2", "system_id = 255", "followers[0].system_id", "1..=254"),
            ("system_id = 2", "system_id = 0", "followers[0].system_id", "1..=254"),
            ("system_id = 1", "system_id = 255", "leader.system_id", "1..=254"),
        ];
        for (from, to, field, allowed) in cases {
            let m = message(with(from, to));
            assert!(
                m.starts_with("test.toml: field `")
                    && m.contains(&format!("`{field}`"))
                    && m.contains(allowed),
                "{to}: {m}"
            );
        }
    }

    #[test]
    fn arrays_of_the_wrong_length_are_refused() {
        for (from, to) in [
            ("offset = [0.0, 0.6]", "offset = [0.0, 0.6, 1.0]"),
            ("k2 = [100.0, 100.0]", "k2 = [100.0]"),
            (
                "initial = [0.0, 0.0, 0.0, 0.0, 0.0]",
                "initial = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
            ),
        ] {
            let m = message(with(from, to));
            assert!(
                m.contains("test.toml") && m.contains("exactly"),
                "{to}: {m}"
            );
        }
    }

    #[test]
    fn the_limits_themselves_are_accepted() {
        let s = with("step = 0.001", "step = 0.1").unwrap();
        assert_eq!(s.steps, 300);
        assert!(
            with("duration = 30.0", "duration = 3600.0").is_err(),
            "3600 s at 1 ms with 3 robots is over the robot-step budget"
        );
        let long = PAPER_TOML
            .replacen("step = 0.001", "step = 0.01", 1)
            .replacen("duration = 30.0", "duration = 3600.0", 1)
            .replacen("delay = 0.4", "delay = 60.0", 1);
        let s = Scenario::from_toml_str(&long, Path::new("long.toml")).unwrap();
        assert_eq!((s.steps, s.delay_steps), (360_000, 6000));
    }

    #[test]
    fn bad_schedule_is_refused() {
        let m = message(with("at = 15.0", "at = -1.0"));
        assert!(m.contains("followers[0].formation[1].at"), "{m}");
    }

    #[test]
    fn a_mission_reference_reads_its_file_next_to_the_scenario() {
        let dir = std::env::temp_dir().join(format!("mission-config-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("m")).unwrap();
        let (lat, lon) = Home::SITL.to_geodetic(4.0, 0.0);
        std::fs::write(
            dir.join("m/a.waypoints"),
            format!(
                "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t-35.363261\t149.16523\t584\t1\n\
                 1\t0\t3\t16\t0\t0\t0\t0\t{lat}\t{lon}\t0\t1\n"
            ),
        )
        .unwrap();
        let circle = r#"reference = { kind = "circle", radius = 1.0, rate = 0.2 }"#;
        let load = |reference: &str| {
            let text = PAPER_TOML.replacen(circle, reference, 1).replacen(
                "predictor = \"robust\"",
                "predictor = \"kinematic\"",
                1,
            );
            std::fs::write(dir.join("s.toml"), text).unwrap();
            Scenario::load(&dir.join("s.toml"))
        };
        let s = load(r#"reference = { kind = "mission", file = "m/a.waypoints", speed = 0.5 }"#)
            .unwrap();
        // From the leader's initial (0, 0) to the waypoint 4 m north, at 0.5 m/s.
        let p = s.reference.at(4.0);
        assert!((p[0] - 2.0).abs() < 1e-3 && p[1].abs() < 1e-3, "{p}");
        assert!((p[2] - 0.5).abs() < 1e-3, "{p}");
        for (reference, needle) in [
            (
                r#"reference = { kind = "mission", file = "m/a.waypoints", speed = 0.0 }"#,
                "field `leader.reference.speed`: must be in (0, 100]",
            ),
            (
                r#"reference = { kind = "mission", file = "m/none.plan", speed = 1.0 }"#,
                "field `leader.reference.file`: cannot read the mission file",
            ),
            (
                r#"reference = { kind = "mission", file = "m/a.waypoints", speed = 1.0, loop = true }"#,
                "unknown field `loop`",
            ),
            (
                "external = true\nmission = { file = \"m/a.waypoints\", speed = 1.0 }",
                "",
            ),
            (
                "reference = { kind = \"hold\", position = [0.0, 0.0] }\n\
                 mission = { file = \"m/a.waypoints\", speed = 1.0 }",
                "field `leader.mission`: only an external leader",
            ),
            (
                "external = true\nmission = { file = \"m/a.waypoints\", speed = 200.0 }",
                "field `leader.mission.speed`",
            ),
        ] {
            match load(reference) {
                Ok(s) if needle.is_empty() => {
                    let m = s.leader_mission.expect("the external leader's mission");
                    assert_eq!((m.mission.waypoints.len(), m.speed), (1, 1.0));
                }
                r => {
                    let m = message(r);
                    assert!(!needle.is_empty() && m.contains(needle), "{reference}: {m}");
                }
            }
        }
        // An error inside the mission file names that file and the line.
        std::fs::write(
            dir.join("m/b.waypoints"),
            "QGC WPL 110\n0 1 0 16 0 0 0 0 1 2 3\n",
        )
        .unwrap();
        let m = message(load(
            r#"reference = { kind = "mission", file = "m/b.waypoints", speed = 1.0 }"#,
        ));
        assert!(
            m.starts_with(&format!(
                "{}: field `line 2`",
                dir.join("m/b.waypoints").display()
            )) && m.contains("12 columns")
                && m.contains("leader.reference.file"),
            "{m}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn missing_file_names_it() {
        let m = format!(
            "{}",
            Scenario::load(Path::new("/nonexistent/x.toml")).unwrap_err()
        );
        assert!(m.contains("/nonexistent/x.toml"), "{m}");
    }
}
