//! The slow wander of a stock firmware's heading estimate about its offset: a first-order
//! Gauss-Markov process of the firmware's measured size and correlation time, seeded per vehicle.

use crate::firmware::{ARDUPILOT_YAW_WANDER, PX4_YAW_WANDER};
use proto::autopilot::Autopilot;
use rand::{RngExt, SeedableRng};
use rand_xorshift::XorShiftRng;

/// A first-order Gauss-Markov process on a fixed step: stationary, with standard deviation
/// `sigma` and correlation time `tau`, drawn exactly at each step
/// (`x' = a x + sigma sqrt(1 - a^2) n`, `a = exp(-step / tau)`), from a seeded generator.
#[derive(Debug, Clone)]
pub(crate) struct Wander {
    sigma: f64,
    a: f64,
    step: f64,
    /// Its value, and the time it is the value of [s].
    x: f64,
    t: f64,
    rng: XorShiftRng,
}

impl Wander {
    pub(crate) fn new((sigma, tau): (f64, f64), step: f64, seed: u64) -> Self {
        let mut w = Self {
            sigma,
            a: (-step / tau).exp(),
            step,
            x: 0.0,
            t: 0.0,
            rng: XorShiftRng::seed_from_u64(seed),
        };
        // Started from its stationary distribution.
        w.x = sigma * w.normal();
        w
    }

    /// A standard normal draw (Box-Muller).
    pub(crate) fn normal(&mut self) -> f64 {
        let u1: f64 = 1.0 - self.rng.random::<f64>();
        let u2: f64 = self.rng.random::<f64>();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// Its value at `t` [s]: stepped on from the last time asked (never back).
    pub(crate) fn at(&mut self, t: f64) -> f64 {
        let root = (1.0 - self.a * self.a).sqrt();
        while self.t + 0.5 * self.step <= t {
            self.x = self.a * self.x + self.sigma * root * self.normal();
            self.t += self.step;
        }
        self.x
    }
}

/// The heading wander of `autopilot`'s estimator (sd [rad], correlation time [s]).
pub(crate) fn yaw_wander(autopilot: Autopilot) -> (f64, f64) {
    match autopilot {
        Autopilot::Px4 => PX4_YAW_WANDER,
        _ => ARDUPILOT_YAW_WANDER,
    }
}
