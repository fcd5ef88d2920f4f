//! Vehicle side of the formation manager, as a pure core: the unicycle plant (eq. 1-3), the
//! disturbance profiles, and the super-twisting controller with nominal-parameter feedback
//! (eq. 10, 21, 23), and the vehicle's MAVLink side (inbox, command and parameter protocols,
//! streams). No I/O and no clock: time comes in through method arguments. The
//! `vehicle-sim` binary and the ground station's simulation world drive it.

pub mod bounds;
pub mod commands;
pub mod controller;
pub mod disturbance;
pub mod file;
pub mod firmware;
pub mod implicit;
pub mod inbox;
pub mod input;
pub mod node;
pub mod nominal;
pub mod params;
pub mod plant;
pub mod px4_ackermann;
pub mod px4_law;
pub mod runtime;
pub mod stock;
pub mod stock_faults;
pub mod stock_fence;
pub mod stock_law;
pub mod streams;
pub mod validity;
pub mod vehicle;
mod wander;

pub use controller::{
    ControlOutput, Controller, ControllerKind, NominalParams, StaGains, SuperTwisting, Target,
};
pub use disturbance::{Disturbance, Sinusoid};
pub use file::{paper_robot, FileError, VehicleFile};
pub use plant::{Input, PlantParams, State, Unicycle};
pub use runtime::{RuntimeConfig, SetpointOutcome, VehicleRuntime};
pub use vehicle::{Vehicle, VehicleConfig};
