//! The wall clock. [`unix_micros_now`] is the one place in `proto` that reads it: the pure
//! cores (`frame`, `signing`, `tlog`, ...) take the time as an argument, and the I/O shells
//! (the ground station's and the vehicles' network loops) call this at their edge and pass
//! the value in, so tests and simulations can hand the cores any time they like.

use std::time::{SystemTime, UNIX_EPOCH};

/// Microseconds since the UNIX epoch, now (0 if the system clock is set before 1970).
pub fn unix_micros_now() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}
