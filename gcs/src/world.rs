//! The simulation world: the ground station's formation manager, the leader and follower
//! vehicles and a constant delay line, all on virtual time and stepped exactly as SCENARIO.md
//! says. Deterministic: no clock, no randomness, no threads.
//!
//! Step k, at t_k = k dt: every robot computes Omega from its state at t_k (the leader tracks
//! its reference, each follower the target that was sent N steps ago); the ground station
//! updates its predictor with the leader's zeta and the input held over the previous step and
//! sends each follower's new target into the delay line; every plant advances one RK4 step.

use nalgebra::{Vector2, Vector4};
use station::config::Scenario;
use station::kernel::{FollowerLane, LeaderLane};
use station::metrics::{Measure, Summary};
use station::predictor::PredictorKind;

/// One follower at one step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FollowerSample {
    /// Its zeta.
    pub zeta: Vector4<f64>,
    /// The target it tracks (arrived from the ground station).
    pub target: Vector4<f64>,
    /// Its sliding variable s.
    pub sliding: Vector2<f64>,
    /// `|p_i - p_o - L_i(t)|` [m].
    pub formation_error: f64,
    /// Its actuator input u over this step.
    pub input: vehicle_sim::Input,
}

/// What happened at one step; borrowed from the world, valid until the next step.
#[derive(Debug, Clone, Copy)]
pub struct StepView<'a> {
    /// Step index k.
    pub k: usize,
    /// t_k [s].
    pub t: f64,
    /// `zeta_o(t_k)`.
    pub leader_zeta: Vector4<f64>,
    /// The leader's target at t_k.
    pub leader_target: Vector4<f64>,
    /// The leader's Omega at t_k.
    pub leader_omega: Vector2<f64>,
    /// The prediction sent at t_k.
    pub prediction_sent: Vector4<f64>,
    /// `zeta_bar_o(t_k - r)`, the prediction that lands at t_k.
    pub prediction_arrived: Vector4<f64>,
    /// `|zeta_o(t_k) - zeta_bar_o(t_k - r)|`.
    pub prediction_error: f64,
    /// The followers, in config order.
    pub followers: &'a [FollowerSample],
    /// The smallest distance between any two vehicles at t_k, leader included [m].
    pub separation: f64,
}

/// The whole closed loop on virtual time: the kernel's lanes ([`station::kernel`]) stepped
/// one after the other, every follower measured.
#[derive(Debug, Clone)]
pub struct World {
    dt: f64,
    steps: usize,
    k: usize,
    leader: LeaderLane,
    followers: Vec<FollowerLane>,
    samples: Vec<FollowerSample>,
    measure: Measure,
    /// System ids, the leader's first (0: none), for the separation's record.
    sysids: Vec<u8>,
    /// Positions at the step, the leader's first, for the separation.
    points: Vec<Vector2<f64>>,
}

impl World {
    /// The world at t = 0 for `scenario` with the ground station running `kind`.
    pub fn new(scenario: &Scenario, kind: PredictorKind) -> Self {
        let leader = LeaderLane::new(scenario, kind);
        let followers = (0..scenario.followers.len())
            .map(|i| FollowerLane::new(scenario, leader.manager(), i))
            .collect();
        Self {
            dt: scenario.dt,
            steps: scenario.steps,
            k: 0,
            leader,
            followers,
            samples: vec![FollowerSample::default(); scenario.followers.len()],
            measure: Measure::new(scenario.metrics),
            sysids: std::iter::once(scenario.leader.system_id)
                .chain(scenario.followers.iter().map(|f| f.robot.system_id))
                .collect(),
            points: Vec::with_capacity(scenario.followers.len() + 1),
        }
    }

    /// True once every step of the scenario has run.
    pub fn done(&self) -> bool {
        self.k >= self.steps
    }

    /// Runs step k and returns what happened at t_k.
    pub fn step(&mut self) -> StepView<'_> {
        let (k, dt) = (self.k, self.dt);
        let t = k as f64 * dt;
        let l = self.leader.step(t, dt);
        let prediction_error = self.measure.prediction(t, &l.zeta, &l.arrived);
        let manager = self.leader.manager();
        for (i, follower) in self.followers.iter_mut().enumerate() {
            let (zeta, target, out) = follower.control(manager.follower_target(i, t), dt);
            let offset = manager.offset(i, t);
            let formation_error = self.measure.formation(t, &zeta, &l.zeta, &offset);
            self.measure.input(i, t, out.input);
            self.samples[i] = FollowerSample {
                zeta,
                target,
                sliding: out.sliding,
                formation_error,
                input: out.input,
            };
            follower.vehicle.advance(t, dt);
        }
        self.points.clear();
        self.points.push(Vector2::new(l.zeta[0], l.zeta[1]));
        self.points.extend(
            self.samples
                .iter()
                .map(|f| Vector2::new(f.zeta[0], f.zeta[1])),
        );
        let sysids = &self.sysids;
        let separation = self.measure.separation(t, &self.points, |i| sysids[i]);
        self.k += 1;
        StepView {
            k,
            t,
            leader_zeta: l.zeta,
            leader_target: l.target,
            leader_omega: l.omega,
            prediction_sent: l.sent,
            prediction_arrived: l.arrived,
            prediction_error,
            followers: &self.samples,
            separation,
        }
    }

    /// Runs to the end, calling `observe` on every step.
    pub fn run(&mut self, mut observe: impl FnMut(&StepView<'_>)) -> Summary {
        while !self.done() {
            let view = self.step();
            observe(&view);
        }
        self.measure.summary()
    }

    /// The metrics so far.
    pub fn summary(&self) -> Summary {
        self.measure.summary()
    }

    /// Each follower's chattering measure so far ([`station::chatter`]).
    pub fn inputs(&self) -> Vec<station::chatter::InputSummary> {
        self.measure.inputs()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(kind: PredictorKind) -> Summary {
        World::new(&Scenario::paper(), kind).run(|_| {})
    }

    #[test]
    fn paper_scenario_reaches_and_holds_the_formation() {
        let mut world = World::new(&Scenario::paper(), PredictorKind::Robust);
        let (mut initial, mut held_before, mut held_after) = (0.0_f64, 0.0_f64, 0.0_f64);
        let summary = world.run(|v| {
            let worst = v
                .followers
                .iter()
                .map(|f| f.formation_error)
                .fold(0.0, f64::max);
            if v.k == 0 {
                initial = worst;
            } else if (5.0..15.0).contains(&v.t) {
                held_before = held_before.max(worst);
            } else if v.t >= 20.0 {
                held_after = held_after.max(worst);
            }
        });
        // Followers start sqrt(0.5^2 + 0.5^2) = 0.71 m from their slots.
        assert!(initial > 0.7, "initial formation error {initial}");
        // Reached within 5 s, held until the switch, reached again within 5 s of the switch.
        assert!(held_before < 0.06, "before the switch: {held_before}");
        assert!(held_after < 0.06, "after the switch: {held_after}");
        assert!(summary.formation_rms_after_switch < 0.03, "{summary:?}");
        // The worst moment is the 0.51 m jump of the offsets at the switch itself.
        assert!(summary.formation_max < 0.55, "{summary:?}");
    }

    #[test]
    fn robust_beats_standard_as_in_fig_5() {
        let standard = run(PredictorKind::Standard);
        let robust = run(PredictorKind::Robust);
        assert!(
            robust.prediction_rms < standard.prediction_rms,
            "{robust:?} vs {standard:?}"
        );
        assert!(
            robust.formation_rms_after_switch < standard.formation_rms_after_switch,
            "{robust:?} vs {standard:?}"
        );
    }
}
