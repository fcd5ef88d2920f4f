//! The `gcs` application around the ground-station core (the `station` crate): the simulators,
//! the shells that drive the core over real links, the run's outputs and the web view.
//!
//! - [`world`]: the closed loop on virtual time (ground station, vehicles, delay line), the
//!   test oracle; [`fleetsim`] the same loop for large fleets on both cores; [`simulate`] what
//!   `gcs simulate` runs; [`sweep`] the parameter grids.
//! - [`driver`]: the ground station's run over links, shared by [`net`] (real time, tokio) and
//!   [`netsim`] (the network world on virtual time).
//! - [`launch`], [`hosting`]: the child processes `gcs up` starts; [`controls`] the
//!   operator's keys and signals.
//! - [`outputs`], [`report`], [`plot`]: the run's files, the summary's CSV/JSON/table forms
//!   and the figures; [`view`] the terminal status and the web view.

pub mod controls;
pub mod driver;
pub mod fleetsim;
pub mod foreign;
pub mod hosting;
pub mod launch;
pub mod net;
pub mod netsim;
pub mod outputs;
pub mod plot;
pub mod report;
pub mod simulate;
pub mod sweep;
pub mod view;
pub mod world;

pub use world::World;
