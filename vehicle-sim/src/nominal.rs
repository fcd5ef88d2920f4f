//! What a vehicle's control law knows: the nominal parameters it believes the plant has, and
//! the target it tracks. Every law (super-twisting, the stock rovers') takes both.

use crate::plant::PlantParams;
use nalgebra::Vector4;
use serde::{Deserialize, Serialize};

/// Parameters the controller believes the plant has.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NominalParams {
    /// Nominal mass m_hat [kg] (paper Table II: 0.16).
    pub mass: f64,
    /// Nominal inertia I_hat [kg m^2] (paper Table II: 1.2e-4).
    pub inertia: f64,
    /// Hand distance l [m], known exactly (0.045).
    pub hand: f64,
}

impl Default for NominalParams {
    fn default() -> Self {
        Self {
            mass: 0.16,
            inertia: 1.2e-4,
            hand: 0.045,
        }
    }
}

impl NominalParams {
    /// The plant these parameters describe exactly: a robot whose true mass and inertia are
    /// what its controller assumes.
    pub fn exact_plant(&self) -> PlantParams {
        PlantParams {
            mass: self.mass,
            inertia: self.inertia,
            hand: self.hand,
        }
    }
}

/// What a robot tracks: a 4-vector `[p*, v*]` (position [m], velocity [m/s]).
pub type Target = Vector4<f64>;
