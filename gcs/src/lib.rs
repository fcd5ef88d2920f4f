//! Ground station of the formation manager, as a pure core plus the outputs it writes.
//!
//! - [`predictor`]: the leader-state predictors (eq. 17-19) with sliding-sum windows.
//! - [`formation`]: the followers' offsets over time.
//! - [`station`]: the formation logic the ground station runs, shared by simulation and network.
//! - [`commander`]: arms the vehicles and puts them in FORMATION mode by command, HOLD on exit.
//! - [`config`]: the scenario files and their validation.
//! - [`world`]: the closed loop on virtual time (ground station, vehicles, delay line).
//! - [`metrics`], [`report`], [`plot`]: the summary, its CSV/JSON/table forms and the figures.

pub mod chatter;
pub mod commander;
pub mod config;
pub mod delay;
pub mod driver;
pub mod external;
pub mod failsafe;
pub mod fleet;
pub mod fleetsim;
pub mod formation;
pub mod ground;
pub mod hosting;
pub mod metrics;
pub mod net;
pub mod netsim;
pub mod outputs;
pub mod plot;
pub mod predictor;
pub mod reference;
pub mod report;
mod ring;
pub mod router;
pub mod schema;
pub mod shapes;
pub mod simulate;
pub mod station;
pub mod stock;
pub mod sweep;
pub mod view;
pub mod world;

pub use config::{ConfigError, Scenario};
pub use predictor::{Predictor, PredictorKind};
pub use world::World;
