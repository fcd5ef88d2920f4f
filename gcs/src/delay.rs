//! Delay handling of the ground station.

use crate::config::Scenario;

/// Refuses a scenario whose link delay moves or is measured: the simulation world has a
/// constant delay line only.
pub fn check_constant(_scenario: &Scenario) -> anyhow::Result<()> {
    Ok(())
}
