//! One step of the closed loop on virtual time, written once: the leader's lane (its
//! reference, its state and input, the ground station's prediction from them and the line of
//! predictions in flight) and a follower's lane (the targets in flight to it and its control),
//! both started with what is in flight before t = 0 ([`FormationManager::resting_target`]).
//! The simulation world (`gcs::world`, the test oracle) and the large-fleet simulator
//! (`gcs::fleetsim`) step these lanes; the ground station's tick sends by the same rule.

use crate::config::Scenario;
use crate::manager::FormationManager;
use crate::predictor::PredictorKind;
use crate::ring::Ring;
use nalgebra::{Vector2, Vector4};
use vehicle_sim::{ControlOutput, Vehicle};

/// The leader's lane at one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeaderStep {
    /// t_k [s].
    pub t: f64,
    /// `zeta_o(t_k)`.
    pub zeta: Vector4<f64>,
    /// The leader's target at t_k.
    pub target: Vector4<f64>,
    /// The leader's Omega at t_k.
    pub omega: Vector2<f64>,
    /// The prediction sent at t_k.
    pub sent: Vector4<f64>,
    /// `zeta_bar_o(t_k - r)`, the prediction that lands at t_k.
    pub arrived: Vector4<f64>,
}

/// The leader and the ground station's formation side.
#[derive(Debug, Clone)]
pub struct LeaderLane {
    vehicle: Vehicle,
    manager: FormationManager,
    predictions: Ring<Vector4<f64>>,
    omega_prev: Vector2<f64>,
}

impl LeaderLane {
    /// The leader of `scenario` at t = 0, the ground station running `kind`.
    pub fn new(scenario: &Scenario, kind: PredictorKind) -> Self {
        let zeta0 = scenario.leader_zeta0();
        Self {
            vehicle: Vehicle::new(&scenario.leader.vehicle),
            manager: FormationManager::new(scenario, kind, scenario.dt),
            predictions: FormationManager::predictions_in_flight(scenario.delay_steps, zeta0),
            omega_prev: Vector2::zeros(),
        }
    }

    /// The ground station's formation side.
    pub fn manager(&self) -> &FormationManager {
        &self.manager
    }

    /// Step at `t`: the leader's target, state and input; the prediction from its state and
    /// the input held over the previous step, sent into the line; the one that lands now; then
    /// the leader advances one step.
    pub fn step(&mut self, t: f64, dt: f64) -> LeaderStep {
        let target = self.manager.leader_target(t);
        let zeta = self.vehicle.zeta();
        let omega = self.vehicle.control(&target, dt).omega;
        let sent = self.manager.on_leader_state(zeta, self.omega_prev);
        self.omega_prev = omega;
        let arrived = self.predictions.shift(sent);
        self.vehicle.advance(t, dt);
        LeaderStep {
            t,
            zeta,
            target,
            omega,
            sent,
            arrived,
        }
    }
}

/// One follower and the targets in flight to it.
#[derive(Debug, Clone)]
pub struct FollowerLane {
    /// The vehicle (advanced by the caller, which may share its disturbance's stages).
    pub vehicle: Vehicle,
    link: Ring<Vector4<f64>>,
}

impl FollowerLane {
    /// Follower `i` of `scenario` at t = 0, with the targets in flight to it.
    pub fn new(scenario: &Scenario, manager: &FormationManager, i: usize) -> Self {
        let zeta0 = scenario.leader_zeta0();
        Self {
            vehicle: Vehicle::new(&scenario.followers[i].robot.vehicle),
            link: manager.in_flight(i, zeta0, scenario.delay_steps, scenario.dt),
        }
    }

    /// The target `sent` now enters the delay line; the follower controls on the one that
    /// lands: its state, that target and its control output.
    pub fn control(
        &mut self,
        sent: Vector4<f64>,
        dt: f64,
    ) -> (Vector4<f64>, Vector4<f64>, ControlOutput) {
        let target = self.link.shift(sent);
        let zeta = self.vehicle.zeta();
        (zeta, target, self.vehicle.control(&target, dt))
    }
}
