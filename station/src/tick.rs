//! The ground station's formation tick: the leader's state, the prediction, every
//! vehicle's setpoint (ours, or a stock follower's encoding), and the sample measured from
//! telemetry. Run from [`GroundStation::poll`] at the setpoint rate.

use crate::ground::{GroundStation, Outgoing, StationEvent};
use crate::metrics::{FollowerRow, TraceRow};
use crate::setpoint::OwnState;
use crate::vehicles::LinkState;
use nalgebra::{Vector2, Vector4};
use proto::autopilot::Autopilot;
use proto::contract::TargetSetpoint;

impl GroundStation {
    /// One formation tick at station time `now`: the leader's state, the prediction, every
    /// vehicle's setpoint, and the sample measured from telemetry.
    pub(crate) fn tick(&mut self, now: f64, out: &mut Vec<Outgoing>) {
        let t = self.scenario_time(now).expect("ticks run only once begun");
        let zeta0 = self.start_state(now);
        let leader_zeta = self.vehicles[&self.leader_id].zeta_at(now).unwrap_or(zeta0);
        self.measure_separation(now);
        self.check_safety(now, t);
        let was_fresh = self.leader_fresh;
        let leader_ok = self.check_leader_fresh(now, t);
        let omega_prev = self.take_leader_omega();
        if self.external_leader && leader_ok && (self.restart_predictor || !was_fresh || t < 0.0) {
            // An external leader is not at the scenario's initial state: its predictor starts
            // from where it is, at rest before (SCENARIO.md's convention), and again after a
            // new track or a stale spell, whose history would be someone else's motion.
            self.formation.restart_predictor(leader_zeta);
            self.restart_predictor = false;
        }
        // Before t = 0 the leader is at rest by definition (SCENARIO.md), so the predictor
        // starts exactly as the simulation world's does.
        let prediction = if t < 0.0 {
            zeta0
        } else {
            if let Some(m) = &mut self.measured {
                m.update(leader_zeta, omega_prev);
            }
            self.formation.on_leader_state(leader_zeta, omega_prev)
        };
        let mut arrived = self.predictions.shift(prediction);
        if let Some(m) = &mut self.measured {
            arrived = m.landed(now).unwrap_or(zeta0);
        }
        self.send_setpoints(now, t, leader_ok, out);
        if t >= 0.0 && t < self.scenario.steps as f64 * self.scenario.dt {
            self.measure(now, t, leader_zeta, arrived);
        }
    }

    /// System id of vehicle `k` of the separation's numbering (0 the leader, i follower i).
    pub(crate) fn vehicle_id(&self, k: usize) -> u8 {
        if k == 0 {
            self.leader_id
        } else {
            self.follower_ids[k - 1]
        }
    }

    /// The separation at `now` from the positions known (telemetry extrapolated to `now`;
    /// a vehicle never heard from is left out): the closest pair ([`crate::separation`]).
    pub(crate) fn measure_separation(&mut self, now: f64) {
        let unknown = Vector2::new(f64::NAN, f64::NAN);
        let position = |id: &u8| {
            self.vehicles[id]
                .zeta_at(now)
                .map_or(unknown, |z| Vector2::new(z[0], z[1]))
        };
        let mut points = std::mem::take(&mut self.separation.points);
        points.clear();
        points.push(position(&self.leader_id));
        points.extend(self.follower_ids.iter().map(position));
        self.separation.closest = crate::separation::closest_pair(&points);
        self.separation.points = points;
    }

    /// The leader's state before t = 0: the scenario's initial one, or for an external leader
    /// its latest state once it reported one.
    pub(crate) fn start_state(&self, now: f64) -> Vector4<f64> {
        let initial = self.scenario.leader_zeta0();
        if self.external_leader {
            return self.vehicles[&self.leader_id]
                .zeta_at(now)
                .unwrap_or(initial);
        }
        initial
    }

    /// Whether the leader is up with fresh telemetry at `now`, announcing each change.
    pub(crate) fn check_leader_fresh(&mut self, now: f64, t: f64) -> bool {
        let leader = &self.vehicles[&self.leader_id];
        let fresh = leader
            .telemetry
            .is_some_and(|(rx, _)| now - rx <= self.cfg.leader_stale_after);
        let contested = now < self.leader_contested_until;
        let leader_ok = leader.state == LinkState::Up && fresh && !contested;
        if leader_ok != self.leader_fresh && t >= 0.0 {
            self.leader_fresh = leader_ok;
            // Stock followers are put in HOLD while it is lost, and back when it is fresh.
            self.commander.leader(now, leader_ok);
            self.take_command_events();
            self.events.push((
                now,
                if leader_ok {
                    StationEvent::LeaderFresh
                } else {
                    StationEvent::LeaderStale
                },
            ));
        }
        leader_ok
    }

    /// The leader's input held over the last tick: the mean of the Omega its telemetry
    /// reported since, or the previous tick's when none arrived.
    pub(crate) fn take_leader_omega(&mut self) -> Vector2<f64> {
        let omega = if self.leader_omega_count > 0 {
            self.leader_omega_sum / self.leader_omega_count as f64
        } else {
            self.leader_omega_last
        };
        self.leader_omega_last = omega;
        self.leader_omega_sum = Vector2::zeros();
        self.leader_omega_count = 0;
        omega
    }

    /// The leader's target (from t = 0) and, while the leader is fresh, every follower's,
    /// stamped with the time it is valid: a follower's lands r after it is sent. A lost
    /// leader's last state is stale: followers are then left without setpoints, so they
    /// coast and then hold rather than chase it.
    pub(crate) fn send_setpoints(
        &mut self,
        now: f64,
        t: f64,
        leader_ok: bool,
        out: &mut Vec<Outgoing>,
    ) {
        let valid_ms = |s: f64| (s * 1000.0).round().max(0.0) as u32;
        let setpoint = |id: u8, valid: f64, target: Vector4<f64>| Outgoing {
            target_system: id,
            message: TargetSetpoint {
                time_of_validity_ms: valid_ms(valid),
                target_system: id,
                position: [target[0], target[1]],
                velocity: [target[2], target[3]],
            }
            .encode(),
        };
        // An external leader drives itself: no setpoint.
        if t >= 0.0 && !self.external_leader && self.commander.setpoints(self.leader_id) {
            let target = self.formation.leader_target(t);
            if let Some(target) = self.fence_target(now, self.leader_id, target, |g| g) {
                out.push(setpoint(self.leader_id, now, target));
            }
        }
        if !leader_ok {
            return;
        }
        let zeta0 = self.start_state(now);
        let delay = self.formation.delay();
        for i in 0..self.follower_ids.len() {
            let id = self.follower_ids[i];
            let (h, target) = match self.measured.as_mut() {
                Some(m) => {
                    // The horizon measured for this follower ([`crate::delay`]).
                    let h = m.horizon(id);
                    let prediction = if t < 0.0 { zeta0 } else { m.predict(h) };
                    if i == 0 {
                        m.sent(now + h, prediction);
                    }
                    if t < 0.0 {
                        (h, self.formation.resting_target(i, zeta0, t + h))
                    } else {
                        (h, prediction + self.formation.offset(i, t + h))
                    }
                }
                None if t < 0.0 => (delay, self.formation.resting_target(i, zeta0, t + delay)),
                None => (delay, self.formation.follower_target(i, t)),
            };
            // Kept in the fence's allowed region ([`crate::safety`]).
            let lead = self.px4_lead(i, id);
            let Some(target) = self.fence_target(now, id, target, lead) else {
                continue;
            };
            match self.stock_setpoint(i, id, now, now + h, target) {
                Some(o) => out.extend(o),
                // Ours, unless held.
                None if self.commander.setpoints(id) => out.push(setpoint(id, now + h, target)),
                None => {}
            }
        }
    }

    /// Before the scenario begins: every stock follower that takes setpoints already (a PX4
    /// vehicle streaming for Offboard, one armed in its mode while the others still arm) is
    /// sent its slot at t = 0, about the leader's state at the start, so it forms up there
    /// and stays in its mode (PX4 leaves Offboard without setpoints).
    pub(crate) fn stage(&mut self, now: f64, out: &mut Vec<Outgoing>) {
        let zeta0 = self.start_state(now);
        let delay = self.formation.delay();
        for i in 0..self.follower_ids.len() {
            let id = self.follower_ids[i];
            let target = self.formation.resting_target(i, zeta0, 0.0);
            let lead = self.px4_lead(i, id);
            let Some(target) = self.fence_target(now, id, target, lead) else {
                continue;
            };
            if let Some(Some(o)) = self.stock_setpoint(i, id, now, now + delay, target) {
                out.push(o);
            }
        }
    }

    /// Where follower `i` (system id `id`) is sent for a target: a PX4 follower's position
    /// setpoint runs ahead of it by its lead ([`crate::setpoint::Px4Lead`]); the others'
    /// is the target itself.
    pub(crate) fn px4_lead(&self, i: usize, id: u8) -> impl Fn(Vector4<f64>) -> Vector4<f64> {
        let lead = (self.scenario.followers[i].autopilot == Autopilot::Px4)
            .then(|| self.stock.get(&id).map(|e| e.px4_lead))
            .flatten();
        move |g| lead.map_or(g, |l| l.lead(g))
    }

    /// A stock follower's setpoint ([`crate::setpoint`]) for `target` landing at `landing`, if
    /// the commander lets it have one now: `Some(None)` when it is to get nothing. `None`
    /// for ours (they get the [`TargetSetpoint`]).
    pub(crate) fn stock_setpoint(
        &mut self,
        i: usize,
        id: u8,
        now: f64,
        landing: f64,
        target: Vector4<f64>,
    ) -> Option<Option<Outgoing>> {
        let autopilot = self.scenario.followers[i].autopilot;
        if autopilot == Autopilot::Formation {
            return None;
        }
        if !self.commander.setpoints(id) {
            return Some(None);
        }
        let own = self.stock_own_state(id);
        let home = self.scenario.home;
        let message = self.stock.get_mut(&id)?.encode(
            autopilot,
            id,
            now,
            landing,
            target,
            own.as_ref(),
            &home,
        )?;
        self.commander.on_setpoint(now, id);
        Some(Some(Outgoing {
            target_system: id,
            message,
        }))
    }

    /// A stock follower's own latest state, with the station time it was sampled at, for the
    /// ArduPilot correction ([`crate::setpoint::ardupilot_velocity`]): its last GLOBAL_POSITION_INT
    /// sample at its station time ([`crate::external::StateSample::time`], which counts from
    /// the fastest delivery). Telemetry is dated as the leader's is: the scenario's delay is
    /// the setpoints' link, the fixed part of the telemetry's latency is not seen.
    pub(crate) fn stock_own_state(&self, id: u8) -> Option<OwnState> {
        let s = self.standard.get(&id)?.0.last()?;
        Some(OwnState {
            time: s.time,
            position: Vector2::new(s.position[0], s.position[1]),
            velocity: Vector2::new(s.velocity[0], s.velocity[1]),
            heading: s.heading,
            turn_rate: s.turn_rate,
        })
    }

    /// Measures the sample at scenario time `t` from the telemetry at hand and adds it to
    /// the trace.
    pub(crate) fn measure(
        &mut self,
        now: f64,
        t: f64,
        leader_zeta: Vector4<f64>,
        arrived: Vector4<f64>,
    ) {
        let prediction_error = self.measure.prediction(t, &leader_zeta, &arrived);
        let separation = match self.separation.closest {
            Some((a, b, d)) => {
                let ids = [self.vehicle_id(a), self.vehicle_id(b)];
                self.measure.add_separation(t, a, b, d, Some(ids));
                d
            }
            None => f64::NAN,
        };
        let mut followers = Vec::with_capacity(self.follower_ids.len());
        for (i, id) in self.follower_ids.iter().enumerate() {
            let v = &self.vehicles[id];
            let robot = &self.scenario.followers[i].robot.vehicle;
            let zeta = v
                .zeta_at(now)
                .unwrap_or_else(|| robot.initial.zeta(robot.plant.hand));
            // A vehicle on standard telemetry reports neither its target nor its input.
            let standard = self.standard.contains_key(id);
            let target = v.telemetry.filter(|_| !standard).map_or(zeta, |(_, tel)| {
                Vector4::new(
                    tel.target_position[0],
                    tel.target_position[1],
                    tel.target_velocity[0],
                    tel.target_velocity[1],
                )
            });
            let offset = self.formation.offset(i, t);
            let formation_error = self.measure.formation(t, &zeta, &leader_zeta, &offset);
            if let Some(bound) = self.divergence_bound {
                // NaN counts as past the bound.
                if self.diverged.is_none() && (formation_error > bound || formation_error.is_nan())
                {
                    self.diverged = Some(format!(
                        "sysid {id} at t = {t:.2} s: formation error {formation_error:.3e} m, \
                         bound {bound:.1} m"
                    ));
                    self.events
                        .push((now, StationEvent::Diverged(*id, formation_error, bound)));
                }
            }
            if let Some((_, tel)) = v.telemetry.filter(|_| !standard) {
                // The chattering measure from what the telemetry reports: the input its
                // controller computed from Omega and the heading (eq. 10).
                let feedback = vehicle_sim::controller::NominalFeedback {
                    params: robot.nominal,
                };
                let omega = Vector2::new(tel.omega[0], tel.omega[1]);
                self.measure.input(i, t, feedback.input(tel.heading, omega));
            }
            followers.push(FollowerRow {
                zeta,
                target,
                formation_error,
            });
        }
        self.trace.rows.push(TraceRow {
            t,
            leader: leader_zeta,
            prediction: arrived,
            prediction_error,
            followers,
            separation,
        });
    }
}
