//! The ground station's formation logic, shared by the simulation world and the networked
//! runtime: the leader's target from its reference, the leader prediction (eq. 17-19), and each
//! follower's target `zeta_bar_o + L_i` (eq. 20) stamped for the moment it will land.

use crate::config::{Reference, Scenario};
use crate::formation::FormationSchedule;
use crate::predictor::{Predictor, PredictorKind};
use crate::ring::Ring;
use nalgebra::{Vector2, Vector4};

/// The formation side of the ground station: pure, time passed in.
#[derive(Debug, Clone)]
pub struct FormationManager {
    reference: Reference,
    schedules: Vec<FormationSchedule>,
    predictor: Predictor,
    delay: f64,
    prediction: Vector4<f64>,
}

impl FormationManager {
    /// A manager for `scenario` whose predictor runs at step `dt` over the scenario's delay.
    /// The delay must be a whole number of `dt` (the scenario's own step always is).
    pub fn new(scenario: &Scenario, kind: PredictorKind, dt: f64) -> Self {
        let steps = (scenario.delay / dt).round() as usize;
        let zeta0 = scenario.leader_zeta0();
        Self {
            reference: scenario.reference.clone(),
            schedules: scenario
                .followers
                .iter()
                .map(|f| f.schedule.clone())
                .collect(),
            predictor: Predictor::new(kind, dt, steps, zeta0),
            delay: scenario.delay,
            prediction: zeta0,
        }
    }

    /// The leader's target at `t`: its reference (not delayed in this setting).
    pub fn leader_target(&self, t: f64) -> Vector4<f64> {
        self.reference.at(t)
    }

    /// Feeds the leader's state `zeta_o(t_k)` and the input held over the previous step, and
    /// returns the new prediction of `zeta_o(t_k + r)`.
    pub fn on_leader_state(
        &mut self,
        zeta: Vector4<f64>,
        omega_prev: Vector2<f64>,
    ) -> Vector4<f64> {
        self.prediction = self.predictor.update(zeta, omega_prev);
        self.prediction
    }

    /// Starts the predictor again for a leader at rest at `zeta` (an external leader, whose
    /// state before the first sample is not the scenario's): as [`FormationManager::new`] does
    /// with the scenario's initial state.
    pub fn restart_predictor(&mut self, zeta: Vector4<f64>) {
        self.predictor.restart(zeta);
        self.prediction = zeta;
    }

    /// The latest prediction.
    pub fn prediction(&self) -> Vector4<f64> {
        self.prediction
    }

    /// Follower `i`'s target, sent at `t_send`: the prediction plus the offset that applies
    /// when it lands, `L_i(t_send + r)` (eq. 20).
    pub fn follower_target(&self, i: usize, t_send: f64) -> Vector4<f64> {
        self.target_from(i, self.prediction, t_send)
    }

    /// Follower `i`'s target from `prediction`, sent at `t_send` (as [`Self::follower_target`]).
    pub fn target_from(&self, i: usize, prediction: Vector4<f64>, t_send: f64) -> Vector4<f64> {
        prediction + self.schedules[i].offset(t_send + self.delay)
    }

    /// What is in flight to follower `i` before t = 0, landing at `landing`: before t = 0 the
    /// leader is at rest at `zeta0` (SCENARIO.md), so a target is `zeta0` plus the offset that
    /// applies when it lands. The one place for this rule: the simulators' delay lines start
    /// with it ([`Self::in_flight`]), and the ground station sends it during `[-r, 0)`.
    pub fn resting_target(&self, i: usize, zeta0: Vector4<f64>, landing: f64) -> Vector4<f64> {
        zeta0 + self.offset(i, landing)
    }

    /// The `n` targets in flight to follower `i` at t = 0 on a step `dt`, landing at
    /// `0, dt, .., (n - 1) dt` ([`Self::resting_target`]).
    pub fn in_flight(
        &self,
        i: usize,
        zeta0: Vector4<f64>,
        n: usize,
        dt: f64,
    ) -> Ring<Vector4<f64>> {
        Ring::from_fn(n, |m| self.resting_target(i, zeta0, m as f64 * dt))
    }

    /// The `n` predictions in flight at t = 0: the leader at rest at `zeta0`.
    pub fn predictions_in_flight(n: usize, zeta0: Vector4<f64>) -> Ring<Vector4<f64>> {
        Ring::filled(n, zeta0)
    }

    /// Follower `i`'s offset at `t`.
    pub fn offset(&self, i: usize, t: f64) -> Vector4<f64> {
        self.schedules[i].offset(t)
    }

    /// Number of followers.
    pub fn followers(&self) -> usize {
        self.schedules.len()
    }

    /// The predictor in use.
    pub fn predictor_kind(&self) -> PredictorKind {
        self.predictor.kind()
    }

    /// The delay r [s].
    pub fn delay(&self) -> f64 {
        self.delay
    }
}
