//! The scenario file's tables as written: every field with its unit, default and range (the
//! table in README.md, "Configuration ranges"), unknown keys refused. [`crate::config`] checks
//! them once into a [`crate::config::Scenario`].
//!
//! The ranges are generous for rover simulations and such that no run overflows, allocates
//! without bound or goes non-finite: at most [`MAX_STEPS`] steps and [`MAX_ROBOT_STEPS`]
//! robot-steps (the trace of every robot is kept in memory), a delay of at most [`MAX_DELAY`]
//! and never longer than the run.

use link_emu::spec::LinkSpec;
use proto::autopilot::Autopilot;
use proto::dialect::{ATTITUDE_DATA, GLOBAL_POSITION_INT_DATA, LOCAL_POSITION_NED_DATA};
use proto::MessageData;
use serde::{Deserialize, Serialize};
use vehicle_sim::bounds::{exact, Range};
use vehicle_sim::ControllerKind;
use vehicle_sim::Sinusoid;

/// `time.step` [s].
pub const STEP: Range = Range {
    lo: 1e-5,
    hi: 0.1,
    unit: "s",
};
/// Longest `time.duration` [s]; also bounds every time in `[metrics]` and the schedules.
pub const MAX_DURATION: f64 = 3600.0;
/// Most steps in a run, `duration / step`.
pub const MAX_STEPS: usize = 10_000_000;
/// Most steps times robots (leader and followers) in a run whose trace is kept in memory
/// (fleets of at most [`crate::config::STREAMED_ABOVE`] followers).
pub const MAX_ROBOT_STEPS: usize = 10_000_000;
/// Most steps times robots in a run of a larger fleet, whose trace is streamed to disk
/// (`gcs simulate`, gcs/src/fleetsim.rs).
pub const MAX_STREAMED_ROBOT_STEPS: usize = 400_000_000;
/// Longest `link.delay` [s].
pub const MAX_DELAY: f64 = 60.0;
/// Most entries of one follower's formation schedule.
pub const MAX_OFFSETS: usize = 10_000;
/// Times of schedules and metric windows [s].
pub(crate) const TIME: Range = Range {
    lo: 0.0,
    hi: MAX_DURATION,
    unit: "s",
};
/// A circle reference's radius [m].
pub(crate) const RADIUS: Range = Range {
    lo: 1e-3,
    hi: 1e4,
    unit: "m",
};
/// A circle reference's angular rate [rad/s].
pub(crate) const REFERENCE_RATE: Range = Range {
    lo: -100.0,
    hi: 100.0,
    unit: "rad/s",
};
/// The ground station's default system id, which no robot may take.
pub(crate) const GCS_ID: u8 = proto::contract::GCS_SYSTEM_ID;
/// The system id of a generated follower that has none (more followers than ids): such a
/// scenario runs on virtual time only ([`Scenario::check_wire`]).
pub const NO_SYSTEM_ID: u8 = 0;

/// Time stepping.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeConfig {
    /// Fixed integration and control step dt [s] (default 0.001), in [1e-5, 0.1].
    #[serde(default = "default_step")]
    pub step: f64,
    /// Length of the run T [s] (default 30), in (0, 3600], a whole number of steps, at most
    /// 10 million steps and 10 million steps times robots.
    #[serde(default = "default_duration")]
    pub duration: f64,
}

fn default_step() -> f64 {
    0.001
}
fn default_duration() -> f64 {
    30.0
}

impl Default for TimeConfig {
    fn default() -> Self {
        Self {
            step: default_step(),
            duration: default_duration(),
        }
    }
}

/// The link between the ground station and the followers: the delay r, and the link
/// emulator's options in its own vocabulary (the `link-emu` flags without their dashes:
/// `loss-down = 10`, `ge-down = "5,30"`, `outage-down = ["19-21"]`, `seed = 3`,
/// `delay-up = 0.05`, ...; see docs/faults.md). The downlink delay is `delay` itself, so
/// `delay-down` is refused here; a downlink delay that moves is `delay-profile-down =
/// "step:0=0.4,10=0.8"` (also `ramp:`, `sine:`, `file:PATH`; docs/control.md), which the
/// link follows while the horizon stays `delay`, or follows the measured delay with
/// `delay = "measured"`.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkConfig {
    /// Constant delay r on the leader-prediction path to every follower [s] (default 0.4),
    /// in [0, 60] and at most the run's duration; must be a whole number of steps.
    pub delay: f64,
    /// Faults and the uplink delay of every follower's link (default none).
    pub emulator: LinkSpec,
    /// `delay = "measured"`: the ground station measures each follower's downlink delay and
    /// predicts over it ([`crate::delay`]); `delay` is then 0 until the first measurement, and
    /// the link's downlink delay is `delay-profile-down` (default 0).
    pub measured: bool,
}

fn default_delay() -> f64 {
    0.4
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            delay: default_delay(),
            emulator: LinkSpec::default(),
            measured: false,
        }
    }
}

impl<'de> Deserialize<'de> for LinkConfig {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let mut table = toml::Table::deserialize(d)?;
        let mut measured = false;
        let delay = match table.remove("delay") {
            None => default_delay(),
            Some(toml::Value::Float(v)) => v,
            Some(toml::Value::Integer(v)) => v as f64,
            Some(toml::Value::String(s)) if s == "measured" => {
                measured = true;
                0.0
            }
            Some(other) => {
                return Err(D::Error::custom(format!(
                    "`delay` must be a number of seconds or \"measured\", got {other}"
                )))
            }
        };
        if table.contains_key("delay-down") {
            return Err(D::Error::custom(
                "`delay-down`: the downlink delay of a scenario is `delay` (r)",
            ));
        }
        let emulator =
            LinkSpec::deserialize(toml::Value::Table(table)).map_err(D::Error::custom)?;
        Ok(Self {
            delay,
            emulator,
            measured,
        })
    }
}

/// The controller every robot runs (paper Table II).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Nominal mass m_hat [kg] (default 0.16), in [1e-3, 1e4].
    #[serde(default = "default_nominal_mass")]
    pub mass: f64,
    /// Nominal inertia I_hat [kg m^2] (default 1.2e-4), in [1e-7, 1e4].
    #[serde(default = "default_nominal_inertia")]
    pub inertia: f64,
    /// Sliding gain lambda per axis [1/s] (default [1, 1]), each in [1e-3, 1e4].
    #[serde(default = "default_lambda", deserialize_with = "exact")]
    pub lambda: [f64; 2],
    /// Super-twisting gain k1 per axis (default [100, 100]), each in [1e-3, 1e4].
    #[serde(default = "default_gain", deserialize_with = "exact")]
    pub k1: [f64; 2],
    /// Super-twisting gain k2 per axis (default [100, 100]), each in [1e-3, 1e4].
    #[serde(default = "default_gain", deserialize_with = "exact")]
    pub k2: [f64; 2],
    /// Discretization of the super-twisting law every robot runs unless its own `controller`
    /// says otherwise: `sta` (explicit Euler, the paper's; default) or `implicit-sta`
    /// (implicit Euler, chattering-free; docs/control.md).
    #[serde(default)]
    pub kind: ControllerKind,
    /// Follow gain `FOLL_POS_P` of the `stock-rover` law [1/s] (default 0.1, ArduPilot's
    /// `AP_Follow` default), in [0, 100]; the super-twisting controllers do not use it.
    #[serde(default = "default_follow_gain")]
    pub foll_pos_p: f64,
}

fn default_follow_gain() -> f64 {
    vehicle_sim::bounds::DEFAULT_FOLLOW_GAIN
}

fn default_nominal_mass() -> f64 {
    0.16
}
fn default_nominal_inertia() -> f64 {
    1.2e-4
}
fn default_lambda() -> [f64; 2] {
    [1.0, 1.0]
}
fn default_gain() -> [f64; 2] {
    [100.0, 100.0]
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            mass: default_nominal_mass(),
            inertia: default_nominal_inertia(),
            lambda: default_lambda(),
            k1: default_gain(),
            k2: default_gain(),
            kind: ControllerKind::default(),
            foll_pos_p: default_follow_gain(),
        }
    }
}

/// A disturbance profile added to a robot's input.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum DisturbanceConfig {
    /// No disturbance.
    #[default]
    Zero,
    /// Constant force [N] and torque [N m].
    Constant {
        /// d_F [N], |d_F| <= 1e6.
        force: f64,
        /// d_tau [N m], |d_tau| <= 1e6.
        torque: f64,
    },
    /// The paper scenario's sinusoids for robot `index` (SCENARIO.md).
    Paper {
        /// Robot index i in the phase 0.7 i: 0 (the leader), 1 or 2, the robots SCENARIO.md
        /// defines.
        index: usize,
    },
    /// Sums of sinusoids, at most 64 terms per channel; |amplitude| <= 1e6,
    /// |rate| <= 1e4 rad/s, |phase| <= 1e4 rad.
    Sinusoids {
        /// Terms of d_F [N].
        #[serde(default)]
        force: Vec<Sinusoid>,
        /// Terms of d_tau [N m].
        #[serde(default)]
        torque: Vec<Sinusoid>,
    },
}

/// [`exact`] for an optional array (with `#[serde(default)]`: absent is `None`).
fn exact_opt<'de, D: serde::Deserializer<'de>, const N: usize>(
    d: D,
) -> Result<Option<[f64; N]>, D::Error> {
    exact(d).map(Some)
}

/// The leader's reference trajectory.
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ReferenceConfig {
    /// `p*(t) = c + (R sin(w t), -R cos(w t))`: with the default centre `c = (0, R)` the
    /// paper's `(R sin(w t), R (1 - cos(w t)))`, starting at the origin heading along x. It
    /// starts at `c - (0, R)` (put the leader's `initial` there). Give the rate or the speed,
    /// not both.
    Circle {
        /// Radius R [m], in [1e-3, 1e4].
        radius: f64,
        /// Angular rate w [rad/s], |w| <= 100 (negative: clockwise).
        #[serde(default)]
        rate: Option<f64>,
        /// Speed along the circle [m/s], |speed| <= 100 and |speed| / R <= 100 rad/s
        /// (negative: clockwise); the rate is speed / R.
        #[serde(default)]
        speed: Option<f64>,
        /// Centre c [m] (default (0, R)), each coordinate |c| <= 1e4.
        #[serde(default, deserialize_with = "exact_opt")]
        centre: Option<[f64; 2]>,
    },
    /// A fixed point.
    Hold {
        /// Position [m], each coordinate |p| <= 1e4.
        #[serde(deserialize_with = "exact")]
        position: [f64; 2],
    },
    /// A straight line from the origin: `p*(t) = speed t (cos heading, sin heading)`.
    Line {
        /// Speed [m/s], in [0, 100].
        speed: f64,
        /// Direction [rad] (default 0: along x), |heading| <= 1e4.
        #[serde(default)]
        heading: f64,
    },
    /// A figure eight through the origin, heading along x+y at the start:
    /// `p*(t) = (A sin(w t), (A / 2) sin(2 w t))`.
    FigureEight {
        /// Half-width A [m], in [1e-3, 1e4].
        size: f64,
        /// Angular rate w [rad/s], |w| <= 100.
        rate: f64,
    },
    /// Waypoints at a constant speed: from the first point to the last along straight
    /// segments, then holding there (or back to the first and round again with `loop`).
    Waypoints {
        /// 2 to 10 000 points [m], each coordinate |p| <= 1e4.
        points: Vec<[f64; 2]>,
        /// Speed along the path [m/s], in (0, 100].
        speed: f64,
        /// Go round again from the last point to the first (default false: hold at the last).
        #[serde(default, rename = "loop")]
        repeat: bool,
    },
    /// A mission file's waypoints at a constant speed (station/src/plan.rs): from the leader's
    /// `initial` position through each waypoint in turn, then holding at the last.
    Mission {
        /// A QGroundControl `.plan` or a `QGC WPL 110` `.waypoints` file, relative to the
        /// scenario file's folder; its waypoints are mapped about `home`.
        file: String,
        /// Speed along the path [m/s], in (0, 100].
        speed: f64,
    },
}

/// An external leader's mission (`[leader] mission`): uploaded to it, then it is put in AUTO
/// and armed (station/src/mission.rs).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeaderMissionConfig {
    /// A QGroundControl `.plan` or a `QGC WPL 110` `.waypoints` file, relative to the
    /// scenario file's folder.
    pub file: String,
    /// Speed along the mission [m/s], in (0, 100], uploaded as its first item
    /// (`MAV_CMD_DO_CHANGE_SPEED`).
    pub speed: f64,
}

/// The leader robot.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeaderConfig {
    /// MAVLink system id (default 1), 1..=254: 0 is the broadcast id, 255 the ground
    /// station's.
    #[serde(default = "default_leader_id")]
    pub system_id: u8,
    /// Initial state [x, y, v, w, th] in [m, m, m/s, rad/s, rad] (default all zero):
    /// |x|, |y| <= 1e4, |v| <= 1e3, |w| <= 1e3, |th| <= 1e3.
    #[serde(default, deserialize_with = "exact")]
    pub initial: [f64; 5],
    /// Input disturbance (default none).
    #[serde(default)]
    pub disturbance: DisturbanceConfig,
    /// Reference trajectory (required, unless the leader is external).
    #[serde(default)]
    pub reference: Option<ReferenceConfig>,
    /// The leader's controller (`sta` or `implicit-sta`; default `controller.kind`).
    #[serde(default)]
    pub controller: Option<ControllerKind>,
    /// The leader is an external MAVLink vehicle, not ours (default false): no reference, no
    /// commands, no setpoints (but its `mission`, if it has one); its state comes from its standard telemetry
    /// ([`crate::external`]), and the predictor must need only states (`kinematic`,
    /// `robust-kinematic` or `none`; the default is then `kinematic`).
    #[serde(default)]
    pub external: bool,
    /// Where an external leader's position comes from: `global` (GLOBAL_POSITION_INT about
    /// `home`, the default) or `local` (LOCAL_POSITION_NED, whose origin must be `home`).
    #[serde(default)]
    pub position: Option<PositionSource>,
    /// An external leader's mission: `{ file = "x.plan", speed = 1.0 }`, uploaded to it before
    /// it is put in AUTO and armed (default none: the leader drives itself).
    #[serde(default)]
    pub mission: Option<LeaderMissionConfig>,
}

/// An external leader, checked (`[leader] external = true`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExternalLeader {
    /// Where its position comes from.
    pub position: PositionSource,
}

fn default_leader_id() -> u8 {
    1
}

/// One entry of a follower's formation schedule.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OffsetConfig {
    /// Time this offset starts to apply [s], in [0, 3600]; the first entry must be at 0.
    pub at: f64,
    /// Offset (x, y) from the leader [m], each coordinate |x| <= 1e4.
    #[serde(deserialize_with = "exact")]
    pub offset: [f64; 2],
    /// Duration of a smooth blend from the previous offset [s] (default 0: a step), in
    /// [0, 3600].
    #[serde(default)]
    pub transition: f64,
}

/// One follower robot.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FollowerConfig {
    /// MAVLink system id (default 2 + the follower's index), 1..=254 and unique: 0 is the
    /// broadcast id, 255 the ground station's.
    pub system_id: Option<u8>,
    /// Initial state [x, y, v, w, th] in [m, m, m/s, rad/s, rad], ranges as the leader's.
    #[serde(deserialize_with = "exact")]
    pub initial: [f64; 5],
    /// Input disturbance (default none).
    #[serde(default)]
    pub disturbance: DisturbanceConfig,
    /// Offsets from the leader over time (1 to 10 000 entries).
    pub formation: Vec<OffsetConfig>,
    /// This follower's own link options in the link emulator's vocabulary (as `[link]`, but
    /// without `delay`), replacing the scenario-wide ones for its link (default: those).
    #[serde(default)]
    pub link: Option<LinkSpec>,
    /// This follower's controller (`sta` or `implicit-sta`; default `controller.kind`).
    #[serde(default)]
    pub controller: Option<ControllerKind>,
    /// The autopilot it runs: `formation` (our vehicle-sim, the default), `ardupilot-rover`
    /// or `px4` ([`proto::autopilot::Autopilot`]).
    #[serde(default)]
    pub autopilot: Autopilot,
    /// A `px4` follower's position setpoint is led along its slot's velocity by its braking
    /// distance ([`crate::setpoint::Px4Lead`]; default true); false sends the slot itself, which
    /// the rover then trails by that distance.
    #[serde(default = "default_px4_lead")]
    pub px4_lead: bool,
}

fn default_px4_lead() -> bool {
    true
}

/// Windows over which the summary metrics are taken (SCENARIO.md, Metrics).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MetricsConfig {
    /// Samples before this time are ignored by every metric [s] (default 2), in [0, 3600].
    #[serde(default = "default_settle")]
    pub from: f64,
    /// The formation switch; `formation_rms_before_switch` ends here [s] (default 15), in
    /// [0, 3600].
    #[serde(default = "default_switch")]
    pub switch: f64,
    /// `formation_rms_after_switch` starts here [s] (default 17), in [0, 3600].
    #[serde(default = "default_after")]
    pub after_switch_from: f64,
}

fn default_settle() -> f64 {
    2.0
}
fn default_switch() -> f64 {
    15.0
}
fn default_after() -> f64 {
    17.0
}

impl Default for MetricsConfig {
    fn default() -> Self {
        Self {
            from: default_settle(),
            switch: default_switch(),
            after_switch_from: default_after(),
        }
    }
}

/// Where an external vehicle's position comes from (`[leader] position`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PositionSource {
    /// GLOBAL_POSITION_INT, mapped about the scenario's `home` (the default).
    #[default]
    Global,
    /// LOCAL_POSITION_NED, whose origin must be the scenario's.
    Local,
}

impl PositionSource {
    /// Its name in configs.
    pub fn name(self) -> &'static str {
        match self {
            PositionSource::Global => "global",
            PositionSource::Local => "local",
        }
    }

    /// The MAVLink id of the message it reads.
    pub fn message_id(self) -> u32 {
        match self {
            PositionSource::Global => GLOBAL_POSITION_INT_ID,
            PositionSource::Local => LOCAL_POSITION_NED_ID,
        }
    }
}

/// ATTITUDE's message id.
pub const ATTITUDE_ID: u32 = ATTITUDE_DATA::ID;
/// LOCAL_POSITION_NED's message id.
pub const LOCAL_POSITION_NED_ID: u32 = LOCAL_POSITION_NED_DATA::ID;
/// GLOBAL_POSITION_INT's message id.
pub const GLOBAL_POSITION_INT_ID: u32 = GLOBAL_POSITION_INT_DATA::ID;
