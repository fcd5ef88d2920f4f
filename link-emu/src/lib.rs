//! The link emulator of the formation manager: a constant delay and seeded
//! faults (loss, bursts, jitter, duplication, reordering, corruption,
//! outages) between a ground-station side and a vehicle side, on whole
//! MAVLink frames.
//!
//! `link` is the pure core (what leaves a link direction and when; no clock,
//! no socket); `spec` is the one vocabulary of the options, read from the
//! command line or a file and checked into `link`'s configs; `relay` is the
//! thin I/O shell that feeds the core frames from two `proto` transports and
//! sends what it releases. With feature `cli` (on by default), `cli` holds
//! the emulator's fault flags as a clap argument group that other programs
//! flatten into their own parser, and the `link-emu` binary parses its
//! command line with the same group and runs a relay.
//! `docs/faults.md` describes the faults for users.

#[cfg(feature = "cli")]
pub mod cli;
pub mod link;
pub mod profile;
#[cfg(feature = "relay")]
pub mod relay;
pub mod spec;
