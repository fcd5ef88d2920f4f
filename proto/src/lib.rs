//! The formation manager's wire layer: MAVLink framing, the message contract
//! shared by the ground station and the vehicles, transports, telemetry logs
//! and the link emulator used to put a delay between them.
//!
//! Pure cores (`address`, `frame`, `contract`, `route`, `link`, `tlog`,
//! `signing`) hold all the logic and never touch a clock or a socket;
//! `transport` and `relay` are the thin I/O shells around them, and `clock`
//! is the one place that reads the wall clock, for those shells.

pub mod address;
pub mod clock;
pub mod contract;
pub mod frame;
pub mod link;
pub mod relay;
pub mod route;
pub mod signing;
pub mod tlog;
pub mod transport;

/// The MAVLink dialect every part of the system speaks.
pub use mavlink::dialects::common as dialect;
pub use mavlink::dialects::common::MavMessage;
