//! The ground station of the formation manager as a pure core: no clock, no socket, no thread.
//! Time comes in through method arguments and frames go out as values; the `gcs` binary's
//! shells (real time and the network world) and its simulators drive it.
//!
//! - [`schema`], [`config`]: the scenario files as written and checked once into a
//!   [`Scenario`]; [`mod@reference`] the leader's paths, [`shapes`] the generated fleets,
//!   [`assignment`] which follower takes which slot at a change of shape.
//! - [`predictor`]: the leader-state predictors (eq. 17-19) with sliding-sum windows;
//!   [`delay`] the measured horizons; [`formation`] the followers' offsets over time.
//! - [`manager`]: the formation logic shared by simulation and network ([`FormationManager`]).
//! - [`ground`]: the ground station itself ([`ground::GroundStation`]): links, the formation
//!   tick, measurement and trace, standard telemetry.
//! - [`commander`]: arms the vehicles and puts them in their mode by command, HOLD on exit;
//!   [`failsafe`] a stock follower's own failsafe; [`external`] the state of a vehicle that is
//!   not ours, [`streams`] the stream rates it is asked for; [`setpoint`] what a stock follower is sent.
//! - [`router`]: where frames go, by system id.
//! - [`metrics`], [`chatter`]: the summary and the input-variation measures.
//! - [`safety`]: the ground station's live checks: separation thresholds (`[safety]`) and
//!   the fence on setpoints and vehicles, holding through the commander.
//! - [`fence`]: the scenario's geofence, checked, and its geometry; [`separation`] the
//!   smallest distance between vehicles and the pairs closer than a distance.
//! - [`plan`]: mission files (`.plan`, `.waypoints`) as the leader's path; [`mission`] the
//!   mission protocol's uploads (an external leader's mission and AUTO, a follower's fence).

pub mod assignment;
pub mod chatter;
pub mod commander;
pub mod config;
pub mod delay;
pub mod external;
pub mod failsafe;
pub mod fence;
pub mod formation;
pub mod ground;
pub mod kernel;
pub mod load;
pub mod manager;
pub mod metrics;
pub mod mission;
pub mod order;
pub mod plan;
pub mod predictor;
pub mod reference;
pub mod ring;
pub mod router;
pub mod safety;
pub mod schema;
pub mod separation;
pub mod setpoint;
pub mod shapes;
pub mod streams;
mod tick;
pub mod vehicles;

pub use config::{ConfigError, Scenario};
pub use manager::FormationManager;
pub use predictor::{Predictor, PredictorKind};
