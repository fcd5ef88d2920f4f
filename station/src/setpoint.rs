//! What the ground station sends a stock follower each tick, in the form its autopilot's
//! guided interface honours. The target is the same as a formation follower's (the predicted
//! leader state plus the offset, at the time the setpoint lands); only its encoding differs:
//!
//! - **ArduPilot Rover** (GUIDED): `SET_POSITION_TARGET_LOCAL_NED` with a velocity and a yaw
//!   rate ([`ardupilot_rover::TURN_RATE_TYPE_MASK`]): GUIDED's *turn rate and speed* form, in
//!   which the firmware's own speed and turn-rate controllers track a signed speed (`vx`'s
//!   sign: backwards too) and a turn rate. The ground station closes the position loop itself
//!   on a *hand point* [`ARDUPILOT_HAND`] ahead of the rover (the point the paper's unicycle
//!   model controls, eq. 1-3): the hand is driven to the slot moved the same distance along the
//!   slot's direction of motion, with the slot's velocity (and the turn of that direction) fed
//!   forward plus [`ARDUPILOT_HAND_P`] times the gap. A hand point can move in any direction
//!   at once, so a slot that falls behind the rover is reached by backing up, not by a loop:
//!   Rover's other velocity form (a heading and a forward speed, type_mask 0x0DC7) turns a
//!   velocity behind it into a U-turn, which on the firmware took a follower 0.57 m off its
//!   slot after the paper's formation switch (docs/rovers.md). The rover's pose at the landing
//!   time comes from its latest telemetry carried forward through the commands still in
//!   flight ([`StockEncoder`]: a Smith predictor with the firmware's measured responses), not
//!   along its current velocity: over a 0.4 s link the commands sent since decide where it
//!   will be.
//! - **PX4** (Offboard): `SET_POSITION_TARGET_GLOBAL_INT` about the scenario's `home`
//!   (`MAV_FRAME_GLOBAL_RELATIVE_ALT_INT`, altitude 0): position with velocity and
//!   acceleration feed-forward ([`px4::POS_VEL_ACC_TYPE_MASK`]); PX4 closes the loop. Latitude
//!   and longitude, not local NED: each real vehicle's EKF origin is its own. PX4's rover
//!   Offboard position mode drives to the position alone (the velocity and acceleration are
//!   sent, and ignored) at the speed of its braking curve, so it would trail a moving slot by
//!   the distance at which that curve asks for the slot's speed; the position is therefore
//!   led along the slot's velocity by that distance ([`Px4Lead`]).
//!
//! Neither autopilot reads a time of validity (ArduPilot takes the target on arrival, PX4
//! stamps it on arrival), so `time_boot_ms` carries the ground station's clock, the sender's
//! time as MAVLink defines the field. The delay is compensated by the prediction alone.

use nalgebra::{Vector2, Vector4};
use proto::autopilot::{ardupilot_rover, px4, Autopilot};
use proto::contract::VEHICLE_COMPONENT_ID;
use proto::dialect::{
    MavFrame, PositionTargetTypemask, SET_POSITION_TARGET_GLOBAL_INT_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use proto::rover::{wrap_pi, Home};
use proto::MavMessage;
use std::collections::VecDeque;

/// Position gain of the ArduPilot follow form [1/s]: a position gap closes with a 2 s time
/// constant. ArduPilot's own `FOLL_POS_P` defaults to 0.1 (a 10 s time constant, made for a
/// vehicle that trails its leader at a distance and lets the gap breathe); a formation has to
/// hold its offsets, so the gap must close faster. The loop it closes has the follower's
/// speed and heading response and what is left of the link delay after the prediction in it
/// (the follower's own position is predicted to the landing time, so the link delay is not a
/// dead time of this loop); with a residual lag `tau` of up to 1 s the loop's phase loss at
/// its crossover is `POS_P x tau` = 0.5 rad, well inside the 1.57 rad (90 deg) that a
/// proportional loop around an integrator keeps stable with some margin. Higher gains chase
/// the telemetry's noise and make the heading weave at small gaps.
pub const ARDUPILOT_POS_P: f64 = 0.5;

/// Speed the ArduPilot velocity command is capped at [m/s]: Rover's `WP_SPEED` default (2 m/s),
/// the speed its GUIDED velocity targets are limited to unless the vehicle is configured
/// otherwise. A capped command keeps its direction.
pub const ARDUPILOT_SPEED_CAP: f64 = 2.0;

/// How far ahead of the rover's reference point its hand point lies [m]: the distance over
/// which a sideways gap becomes a turn (turn rate = sideways speed / distance). A quarter of
/// a metre suits a rover of half a metre (ArduPilot's skid-steered SITL model, a 6 V Wild
/// Thumper); a shorter hand turns harder for the same gap.
pub const ARDUPILOT_HAND: f64 = 0.25;

/// Gain of the hand point's position loop [1/s]: a gap closes with a 1 s time constant. The
/// loop's dead time is small once the rover's pose is predicted through the commands in
/// flight; what is left is the firmware's speed response (about 0.25 s).
pub const ARDUPILOT_HAND_P: f64 = 1.0;

/// Turn rate the ArduPilot command is capped at [rad/s]: Rover's `ATC_STR_RAT_MAX` default,
/// 120 deg/s.
pub const ARDUPILOT_TURN_RATE_CAP: f64 = 2.094;

/// Time constant of the firmware's speed response to a speed command [s]: measured on
/// ArduPilot Rover's SITL (`rover-skid`) in GUIDED, a step from 0 to 0.2 m/s reached 0.15 m/s
/// in 0.4 s and 0.2 m/s in 0.7 s (docs/rovers.md). Its turn-rate response is faster than the
/// telemetry resolves and is taken as immediate.
pub const ARDUPILOT_SPEED_LAG: f64 = 0.25;

/// Below this speed [m/s] the slot's direction of motion is undefined: the rover's own
/// heading is used for the hand point's lead.
const SLOT_SPEED_MIN: f64 = 0.05;

/// How far back the rover's track is measured for its heading's bias [s]: the chord from the
/// position this long ago to the latest one, whose direction on a steady turn is the heading
/// half way along it ([`HeadingBias`]). A second at 1 m/s is a metre of chord, long against the
/// positions' centimetre noise.
const TRACK_BASELINE: f64 = 1.0;

/// Below this speed along the chord [m/s] the track's direction is too noisy to check the
/// heading against: the bias is left as it is.
const TRACK_SPEED_MIN: f64 = 0.1;

/// Time constant of the heading bias's estimate [s]: long against the chord's noise, short
/// against how slowly an estimator's yaw error drifts (on the SITL its 5 s means stayed within
/// 0.021-0.028 rad over 40 s, measured).
const TRACK_BIAS_TAU: f64 = 5.0;

/// A heading further than this from the track's direction [rad] is not a bias to learn
/// (backing up, turning on the spot, a jump): that chord is ignored, and the estimate is kept
/// within it.
const TRACK_BIAS_MAX: f64 = 0.3;

/// Step of the Smith predictor's integration [s].
const PREDICT_STEP: f64 = 0.01;

/// The largest acceleration feed-forward sent to PX4 [m/s^2]: a finite difference of two
/// predictions that jumped (a leader sample after a gap) is not an acceleration to follow.
pub const PX4_ACCEL_LIMIT: f64 = 2.0;

/// How far ahead of a moving slot a PX4 rover's position setpoint is put, so that the rover
/// settles on the slot and not behind it.
///
/// PX4's rover position controllers (`AckermannPosControl`, `DifferentialPosControl`) drive
/// towards the position setpoint at the speed from which they can still brake to a stop there,
/// `math::trajectory::computeMaxSpeedFromDistance(RO_JERK_LIM, RO_DECEL_LIM, distance, 0)`:
/// `v(d) = (sqrt(b^2 + 8 a d) - b) / 2` with `b = 4 a^2 / j`. Behind a target that moves at `v`
/// the rover settles where that speed is `v`, at `d(v) = (v^2 + b v) / (2 a)`; a setpoint that
/// far ahead of the slot along its velocity puts the rover on the slot. With the limits of
/// PX4's SIH Ackermann rover (airframe 10045: `RO_DECEL_LIM` 3 m/s^2, `RO_JERK_LIM` 10 m/s^3,
/// the defaults here, not read from the vehicle) `d(v) = 0.6 s v + v^2 / 6 m/s^2`: 0.42 m at
/// 0.6 m/s. The speed controller's lag adds nothing at a steady speed; the rover's own speed
/// deficit under its open-loop throttle (SIH: 0.615 m/s asked for 0.6) leaves about 1 cm.
/// Measured on the SIH rover on a 3 m circle at 0.2 rad/s: 0.40 m RMS without the lead,
/// 0.055 m with it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4Lead {
    /// `RO_DECEL_LIM` [m/s^2]; 0 or less: no lead (the firmware has no braking curve then).
    pub decel: f64,
    /// `RO_JERK_LIM` [m/s^3]; 0 or less: no lead.
    pub jerk: f64,
    /// `RO_SPEED_LIM` [m/s]: the braking curve's speed is capped there, so no lead beyond the
    /// distance at which it reaches it.
    pub speed_limit: f64,
}

impl Default for Px4Lead {
    /// Airframe 10045's (PX4 SIH Ackermann rover): 3 m/s^2, 10 m/s^3, 3 m/s.
    fn default() -> Self {
        Self {
            decel: 3.0,
            jerk: 10.0,
            speed_limit: 3.0,
        }
    }
}

impl Px4Lead {
    /// No lead: the slot itself is sent.
    pub const OFF: Px4Lead = Px4Lead {
        decel: 0.0,
        jerk: 0.0,
        speed_limit: 0.0,
    };

    /// The distance [m] behind a target moving at `speed` [m/s] at which the braking curve
    /// asks for `speed` (0 without a curve, or for a speed that is not finite and positive).
    pub fn distance(&self, speed: f64) -> f64 {
        if !(self.decel > 0.0 && self.jerk > 0.0 && speed.is_finite() && speed > 0.0) {
            return 0.0;
        }
        let v = speed.min(self.speed_limit.max(0.0));
        let b = 4.0 * self.decel * self.decel / self.jerk;
        (v * v + b * v) / (2.0 * self.decel)
    }

    /// `target` (position, velocity) with its position moved [`Px4Lead::distance`] along its
    /// velocity.
    pub fn lead(&self, target: Vector4<f64>) -> Vector4<f64> {
        let v = Vector2::new(target[2], target[3]);
        let speed = v.norm();
        let d = self.distance(speed);
        if d == 0.0 {
            return target;
        }
        let p = Vector2::new(target[0], target[1]) + v * (d / speed);
        Vector4::new(p[0], p[1], target[2], target[3])
    }
}

/// A follower's own state from its telemetry: the station-clock time the sample was taken at
/// (not when it arrived), position and velocity in the scenario frame (x north, y east).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OwnState {
    /// Station time of the sample [s].
    pub time: f64,
    /// Position [m].
    pub position: Vector2<f64>,
    /// Velocity [m/s].
    pub velocity: Vector2<f64>,
    /// Heading [rad] from north toward east.
    pub heading: f64,
    /// Turn rate [rad/s].
    pub turn_rate: f64,
}

impl OwnState {
    /// Its position moved along its velocity to station time `at`.
    pub fn position_at(&self, at: f64) -> Vector2<f64> {
        self.position + self.velocity * (at - self.time)
    }
}

/// The ArduPilot follow-form velocity for `target` (position, velocity) landing at station time
/// `landing`, from the follower's `own` state (none yet: the target's velocity alone): the
/// target velocity plus [`ARDUPILOT_POS_P`] x (target position - own position at landing),
/// capped at [`ARDUPILOT_SPEED_CAP`].
pub fn ardupilot_velocity(
    target: Vector4<f64>,
    landing: f64,
    own: Option<&OwnState>,
) -> Vector2<f64> {
    let mut v = Vector2::new(target[2], target[3]);
    if let Some(own) = own {
        let gap = Vector2::new(target[0], target[1]) - own.position_at(landing);
        v += gap * ARDUPILOT_POS_P;
    }
    let speed = v.norm();
    if speed > ARDUPILOT_SPEED_CAP {
        v *= ARDUPILOT_SPEED_CAP / speed;
    }
    v
}

/// A rover's pose: position [m], heading [rad].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Reference point (x north, y east) [m].
    pub position: Vector2<f64>,
    /// Heading [rad] from north toward east.
    pub heading: f64,
}

fn unit(a: f64) -> Vector2<f64> {
    Vector2::new(a.cos(), a.sin())
}

fn left(a: f64) -> Vector2<f64> {
    Vector2::new(-a.sin(), a.cos())
}

/// The hand-point law: the signed speed [m/s] and turn rate [rad/s] that drive the rover at
/// `pose` (at the landing time) so that its hand point, [`ARDUPILOT_HAND`] ahead, follows the
/// slot `target` (position, velocity) moved the same distance along the slot's direction of
/// motion, that direction turning at `target_turn` [rad/s]. Capped at
/// [`ARDUPILOT_SPEED_CAP`] (the hand's speed, keeping its direction) and
/// [`ARDUPILOT_TURN_RATE_CAP`].
pub fn ardupilot_speed_and_turn(target: Vector4<f64>, target_turn: f64, pose: &Pose) -> (f64, f64) {
    let l = ARDUPILOT_HAND;
    let theta = pose.heading;
    let slot_v = Vector2::new(target[2], target[3]);
    let psi = if slot_v.norm() > SLOT_SPEED_MIN {
        slot_v[1].atan2(slot_v[0])
    } else {
        theta
    };
    let hand_target = Vector2::new(target[0], target[1]) + unit(psi) * l;
    let hand_target_v = slot_v + left(psi) * (l * target_turn);
    let hand = pose.position + unit(theta) * l;
    let mut hand_v = hand_target_v + (hand_target - hand) * ARDUPILOT_HAND_P;
    let speed = hand_v.norm();
    if speed > ARDUPILOT_SPEED_CAP {
        hand_v *= ARDUPILOT_SPEED_CAP / speed;
    }
    let v = unit(theta).dot(&hand_v);
    let w = (left(theta).dot(&hand_v) / l).clamp(-ARDUPILOT_TURN_RATE_CAP, ARDUPILOT_TURN_RATE_CAP);
    if v.is_finite() && w.is_finite() {
        (v, w)
    } else {
        (0.0, 0.0)
    }
}

/// SET_POSITION_TARGET_LOCAL_NED in GUIDED's turn rate and speed form: the signed speed in
/// `vx` (Rover takes |(vx, vy)| as the speed and vx's sign as the direction), the turn rate in
/// `yaw_rate`.
pub fn ardupilot_turn_setpoint(
    target_system: u8,
    time_boot_ms: u32,
    speed: f64,
    turn_rate: f64,
) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        x: 0.0,
        y: 0.0,
        z: 0.0,
        vx: speed as f32,
        vy: 0.0,
        vz: 0.0,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: 0.0,
        yaw_rate: turn_rate as f32,
        type_mask: PositionTargetTypemask::from_bits_retain(ardupilot_rover::TURN_RATE_TYPE_MASK),
        target_system,
        target_component: VEHICLE_COMPONENT_ID,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
}

/// The SET_POSITION_TARGET_GLOBAL_INT PX4's Offboard tracks: `target` (position about `home`,
/// velocity) and the acceleration feed-forward `accel`, altitude 0 relative to home.
pub fn px4_setpoint(
    target_system: u8,
    time_boot_ms: u32,
    home: &Home,
    target: Vector4<f64>,
    accel: Vector2<f64>,
) -> MavMessage {
    let (lat, lon) = home.to_geodetic(target[0], target[1]);
    // The *_INT frame number (6), deprecated in the dialect in favour of 3 but the one PX4's
    // receiver matches for this message.
    #[allow(deprecated)]
    let frame = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT;
    MavMessage::SET_POSITION_TARGET_GLOBAL_INT(SET_POSITION_TARGET_GLOBAL_INT_DATA {
        time_boot_ms,
        lat_int: (lat * 1e7).round() as i32,
        lon_int: (lon * 1e7).round() as i32,
        alt: 0.0,
        vx: target[2] as f32,
        vy: target[3] as f32,
        vz: 0.0,
        afx: accel[0] as f32,
        afy: accel[1] as f32,
        afz: 0.0,
        yaw: 0.0,
        yaw_rate: 0.0,
        type_mask: PositionTargetTypemask::from_bits_retain(px4::POS_VEL_ACC_TYPE_MASK),
        target_system,
        target_component: VEHICLE_COMPONENT_ID,
        coordinate_frame: frame,
    })
}

/// The most commands an ArduPilot follower's encoder keeps for its predictor: 10 s at 50 Hz.
const COMMANDS_KEPT: usize = 500;

/// The bias of a follower's reported heading against the direction its reported positions
/// move in: what the predictor subtracts before carrying the pose along the heading. An
/// autopilot's yaw is an estimate (compass, its filter's alignment) while its position is
/// pinned by GNSS; ArduPilot Rover's SITL (`rover-skid`) after a cold boot reported a yaw, and
/// a velocity, 0.024-0.025 rad clockwise of its track on the 10 m circle (two rovers, three
/// runs, measured), and a heading that is off turns every prediction through a 0.5 s link
/// sideways: 0.035 m of steady error to the outside of the turn there.
/// The estimate is each chord's direction against the reported heading half way along it
/// (the mean of its ends' headings: exact on a steady turn), low-passed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HeadingBias {
    /// (station time, position, heading) of the samples within [`TRACK_BASELINE`], oldest
    /// first.
    samples: VecDeque<(f64, Vector2<f64>, f64)>,
    /// The estimate [rad]: reported heading minus track direction.
    bias: f64,
}

impl HeadingBias {
    /// The estimate [rad]: reported heading minus the direction of motion.
    pub fn bias(&self) -> f64 {
        self.bias
    }

    /// Takes a telemetry sample (each sample once; repeats and older ones are ignored).
    pub fn observe(&mut self, own: &OwnState) {
        if !(own.time.is_finite()
            && own.heading.is_finite()
            && own.position[0].is_finite()
            && own.position[1].is_finite())
        {
            return;
        }
        if self.samples.back().is_some_and(|s| own.time <= s.0) {
            return;
        }
        // The oldest sample at least a baseline back is the chord's start; older ones go.
        while self.samples.len() > 1 && own.time - self.samples[1].0 >= TRACK_BASELINE {
            self.samples.pop_front();
        }
        if let Some(&(t0, p0, h0)) = self.samples.front() {
            let dt = own.time - t0;
            let chord = own.position - p0;
            if (TRACK_BASELINE..2.0 * TRACK_BASELINE).contains(&dt)
                && chord.norm() >= TRACK_SPEED_MIN * dt
            {
                let mid = h0 + wrap_pi(own.heading - h0) / 2.0;
                let sample = wrap_pi(mid - chord[1].atan2(chord[0]));
                if sample.abs() <= TRACK_BIAS_MAX {
                    let step =
                        (own.time - self.samples.back().map_or(own.time, |s| s.0)) / TRACK_BIAS_TAU;
                    self.bias += (sample - self.bias) * step.clamp(0.0, 1.0);
                }
            }
        }
        self.samples
            .push_back((own.time, own.position, own.heading));
    }
}

/// What a stock follower's encoder remembers between ticks: the last target velocity (PX4's
/// acceleration feed-forward, the turn of an ArduPilot slot's direction), and an ArduPilot
/// follower's commands by the time they land, for the Smith predictor of its pose.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StockEncoder {
    last: Option<(f64, Vector2<f64>)>,
    /// (landing time, speed, turn rate) of the commands sent, oldest first.
    commands: VecDeque<(f64, f64, f64)>,
    /// How far a PX4 follower's position is led along the slot's velocity.
    pub px4_lead: Px4Lead,
    /// An ArduPilot follower's heading bias against its track.
    heading_bias: HeadingBias,
}

impl StockEncoder {
    /// An encoder whose PX4 positions are led by [`Px4Lead::default`], or not at all.
    pub fn with_px4_lead(lead: bool) -> Self {
        Self {
            px4_lead: if lead {
                Px4Lead::default()
            } else {
                Px4Lead::OFF
            },
            ..Self::default()
        }
    }

    /// The setpoint for a follower running `autopilot` (None for ours: they get
    /// [`proto::contract::TargetSetpoint`]), for `target` landing at station time `landing`,
    /// sent at station time `now`.
    #[allow(clippy::too_many_arguments)]
    pub fn encode(
        &mut self,
        autopilot: Autopilot,
        target_system: u8,
        now: f64,
        landing: f64,
        target: Vector4<f64>,
        own: Option<&OwnState>,
        home: &Home,
    ) -> Option<MavMessage> {
        let ms = (now * 1000.0).round().clamp(0.0, f64::from(u32::MAX)) as u32;
        match autopilot {
            Autopilot::Formation => None,
            Autopilot::ArdupilotRover => {
                let v = Vector2::new(target[2], target[3]);
                let turn = match self.last {
                    Some((t, last))
                        if landing > t
                            && last.norm() > SLOT_SPEED_MIN
                            && v.norm() > SLOT_SPEED_MIN =>
                    {
                        let cross = last[0] * v[1] - last[1] * v[0];
                        (cross.atan2(last.dot(&v)) / (landing - t))
                            .clamp(-ARDUPILOT_TURN_RATE_CAP, ARDUPILOT_TURN_RATE_CAP)
                    }
                    _ => 0.0,
                };
                self.last = Some((landing, v));
                if let Some(own) = own {
                    self.heading_bias.observe(own);
                }
                // Without telemetry yet the rover's heading is unknown: it is kept still.
                let (speed, rate) = own.map_or((0.0, 0.0), |own| {
                    ardupilot_speed_and_turn(target, turn, &self.predict(own, landing))
                });
                self.commands.push_back((landing, speed, rate));
                while self.commands.len() > COMMANDS_KEPT {
                    self.commands.pop_front();
                }
                Some(ardupilot_turn_setpoint(target_system, ms, speed, rate))
            }
            Autopilot::Px4 => {
                let v = Vector2::new(target[2], target[3]);
                let mut a = match self.last {
                    Some((t, last)) if landing > t => (v - last) / (landing - t),
                    _ => Vector2::zeros(),
                };
                if a.norm() > PX4_ACCEL_LIMIT {
                    a *= PX4_ACCEL_LIMIT / a.norm();
                }
                self.last = Some((landing, v));
                let led = self.px4_lead.lead(target);
                Some(px4_setpoint(target_system, ms, home, led, a))
            }
        }
    }
}

impl StockEncoder {
    /// An ArduPilot follower's pose at station time `at`: its latest telemetry `own` (its
    /// heading less the bias its track shows, [`HeadingBias`]) carried forward through the
    /// commands that take effect after it was sampled (each from its landing time until the
    /// next one's; before the first, the speed and turn rate it reported), the speed following
    /// each command with [`ARDUPILOT_SPEED_LAG`], the turn rate at once.
    pub fn predict(&self, own: &OwnState, at: f64) -> Pose {
        let mut p = own.position;
        let mut theta = own.heading - self.heading_bias.bias();
        let mut v = own.velocity.dot(&unit(theta));
        let mut w = own.turn_rate;
        // The command in effect at the sample's time, then each later one in turn.
        let mut next = self.commands.partition_point(|c| c.0 <= own.time);
        let mut command = next.checked_sub(1).map(|i| self.commands[i]);
        let mut t = own.time;
        let steps = ((at - t) / PREDICT_STEP).ceil().clamp(0.0, 1000.0) as usize;
        for _ in 0..steps {
            let dt = PREDICT_STEP.min(at - t);
            if dt <= 0.0 {
                break;
            }
            while next < self.commands.len() && self.commands[next].0 <= t {
                command = Some(self.commands[next]);
                next += 1;
            }
            if let Some((_, speed, rate)) = command {
                v += (speed - v) * (dt / ARDUPILOT_SPEED_LAG).min(1.0);
                w = rate;
            }
            theta += w * dt;
            p += unit(theta) * (v * dt);
            t += dt;
        }
        Pose {
            position: p,
            heading: theta,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn own(time: f64, p: [f64; 2], v: [f64; 2], heading: f64) -> OwnState {
        OwnState {
            time,
            position: Vector2::new(p[0], p[1]),
            velocity: Vector2::new(v[0], v[1]),
            heading,
            turn_rate: 0.0,
        }
    }

    fn turn_setpoint(m: MavMessage) -> SET_POSITION_TARGET_LOCAL_NED_DATA {
        match m {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) => d,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn ardupilot_gets_speed_and_turn_rate_from_the_hand_point() {
        let home = Home::SITL;
        // Slot at (10, 0) moving north at 1 m/s; the rover exactly where the law puts it
        // (heading north, its hand on the slot moved 0.25 m north, at the landing time).
        let target = Vector4::new(10.0, 0.0, 1.0, 0.0);
        let mut enc = StockEncoder::default();
        let at = own(2.4, [10.0, 0.0], [1.0, 0.0], 0.0);
        let d = turn_setpoint(
            enc.encode(
                Autopilot::ArdupilotRover,
                3,
                2.0,
                2.4,
                target,
                Some(&at),
                &home,
            )
            .unwrap(),
        );
        assert_eq!(d.type_mask.bits(), 0x05C7, "velocity and yaw rate");
        assert_eq!(d.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!(
            (d.target_system, d.target_component, d.time_boot_ms),
            (3, 1, 2000)
        );
        assert!(
            (d.vx - 1.0).abs() < 1e-6 && d.vy == 0.0 && d.yaw_rate.abs() < 1e-6,
            "{d:?}"
        );
        assert_eq!((d.x, d.y, d.afx, d.afy, d.yaw), (0.0, 0.0, 0.0, 0.0, 0.0));
        // A gap to the left (west) becomes a left turn, at the same forward speed.
        let (v, w) = ardupilot_speed_and_turn(
            target,
            0.0,
            &Pose {
                position: Vector2::new(10.0, 0.2),
                heading: 0.0,
            },
        );
        assert!(
            (v - 1.0).abs() < 1e-9 && (w - (-0.2 / ARDUPILOT_HAND)).abs() < 1e-9,
            "{v} {w}"
        );
        // A slot that fell behind the rover is reached backwards, not by a U-turn.
        let (v, w) = ardupilot_speed_and_turn(
            Vector4::new(9.0, 0.0, 0.0, 0.0),
            0.0,
            &Pose {
                position: Vector2::new(10.0, 0.0),
                heading: 0.0,
            },
        );
        assert!((v + 1.0).abs() < 1e-9 && w.abs() < 1e-9, "{v} {w}");
        // Far away: the hand's speed is capped, the turn rate too.
        let (v, w) = ardupilot_speed_and_turn(
            Vector4::new(0.0, 100.0, 0.0, 0.0),
            0.0,
            &Pose {
                position: Vector2::zeros(),
                heading: 0.0,
            },
        );
        assert!(
            v.abs() <= ARDUPILOT_SPEED_CAP + 1e-9 && w == ARDUPILOT_TURN_RATE_CAP,
            "{v} {w}"
        );
        // A slot turning at 0.2 rad/s leads the hand sideways by 0.25 m x 0.2 rad/s.
        let (_, w) = ardupilot_speed_and_turn(
            target,
            0.2,
            &Pose {
                position: Vector2::new(10.0, 0.0),
                heading: 0.0,
            },
        );
        assert!((w - 0.2).abs() < 1e-9, "{w}");
        // No telemetry yet: kept still.
        let d = turn_setpoint(
            StockEncoder::default()
                .encode(Autopilot::ArdupilotRover, 3, 2.0, 2.4, target, None, &home)
                .unwrap(),
        );
        assert_eq!((d.vx, d.yaw_rate), (0.0, 0.0));
        // Non-finite inputs give a standing command, never NaN on the wire.
        let (v, w) = ardupilot_speed_and_turn(
            Vector4::new(f64::NAN, 0.0, 0.0, 0.0),
            0.0,
            &Pose {
                position: Vector2::zeros(),
                heading: 0.0,
            },
        );
        assert_eq!((v, w), (0.0, 0.0));
    }

    #[test]
    fn the_rovers_pose_is_carried_through_the_commands_in_flight() {
        let home = Home::SITL;
        let mut enc = StockEncoder::default();
        // Commands landing from 1.0 s: the first (rover still, heading north) asks 1 m/s
        // forward (its slot 1 m ahead, its hand's target 1 m ahead of the hand).
        let here = own(0.9, [0.0, 0.0], [0.0, 0.0], 0.0);
        let ahead = Vector4::new(1.0, 0.0, 0.0, 0.0);
        enc.encode(
            Autopilot::ArdupilotRover,
            2,
            0.6,
            1.0,
            ahead,
            Some(&here),
            &home,
        );
        // Without the commands in flight the rover would be predicted where it stood; with
        // them it has moved forward by the time the next command lands.
        let p = enc.predict(&here, 2.0);
        let lag = ARDUPILOT_SPEED_LAG;
        // v(t) = 1 - exp(-(t - 1) / lag) from 1 s: travelled (1 - lag (1 - exp(-1 / lag))).
        let expect = 1.0 - lag * (1.0 - (-1.0 / lag).exp());
        assert!((p.position[0] - expect).abs() < 0.02, "{p:?} vs {expect}");
        assert!(p.position[1].abs() < 1e-9 && p.heading == 0.0);
        // Before the first command lands, the rover keeps what it reported.
        let moving = own(0.5, [0.0, 0.0], [0.5, 0.0], 0.0);
        let p = enc.predict(&moving, 1.0);
        assert!((p.position[0] - 0.25).abs() < 1e-9, "{p:?}");
        // A turn-rate command turns the predicted heading.
        let mut enc = StockEncoder::default();
        let left = Vector4::new(0.0, 0.25, 0.0, 0.0);
        let d = turn_setpoint(
            enc.encode(
                Autopilot::ArdupilotRover,
                2,
                0.0,
                0.0,
                left,
                Some(&own(0.0, [0.0, 0.0], [0.0, 0.0], 0.0)),
                &home,
            )
            .unwrap(),
        );
        let p = enc.predict(&own(0.0, [0.0, 0.0], [0.0, 0.0], 0.0), 0.5);
        assert!(d.yaw_rate > 0.0);
        assert!(
            (p.heading - f64::from(d.yaw_rate) * 0.5).abs() < 1e-6,
            "{p:?} {d:?}"
        );
    }

    #[test]
    fn px4_position_is_led_by_the_braking_distance_of_its_curve() {
        use vehicle_sim::px4_law::max_speed_from_distance;
        let lead = Px4Lead::default();
        // Airframe 10045: d(v) = 0.6 s v + v^2 / 6: 0.42 m at 0.6 m/s.
        assert!(
            (lead.distance(0.6) - 0.42).abs() < 1e-12,
            "{}",
            lead.distance(0.6)
        );
        // At that distance PX4's braking curve asks for exactly the slot's speed.
        for v in [0.05, 0.2, 0.6, 1.0, 2.5] {
            let d = lead.distance(v);
            let asked = max_speed_from_distance(lead.jerk, lead.decel, d, 0.0);
            assert!((asked - v).abs() < 1e-9, "{v}: {d} m gives {asked}");
        }
        // Capped at the speed limit, none at rest or without a curve.
        assert_eq!(lead.distance(10.0), lead.distance(3.0));
        assert_eq!(lead.distance(0.0), 0.0);
        assert_eq!(lead.distance(f64::NAN), 0.0);
        let none = Px4Lead { decel: 0.0, ..lead };
        assert_eq!(none.distance(1.0), 0.0);
        // Along the velocity, the velocity kept; a standing slot is not moved.
        let t = Vector4::new(1.0, 2.0, 0.36, 0.48);
        let led = lead.lead(t);
        let d = lead.distance(0.6);
        assert!(
            (led[0] - (1.0 + 0.6 * d)).abs() < 1e-12 && (led[1] - (2.0 + 0.8 * d)).abs() < 1e-12
        );
        assert_eq!((led[2], led[3]), (0.36, 0.48));
        let still = Vector4::new(1.0, 2.0, 0.0, 0.0);
        assert_eq!(lead.lead(still), still);
        // The encoder sends the led position.
        let home = Home::SITL;
        let mut enc = StockEncoder::default();
        let Some(MavMessage::SET_POSITION_TARGET_GLOBAL_INT(m)) =
            enc.encode(Autopilot::Px4, 2, 0.6, 1.0, t, None, &home)
        else {
            panic!("a PX4 setpoint")
        };
        let (lat, lon) = home.to_geodetic(led[0], led[1]);
        assert_eq!(
            (m.lat_int, m.lon_int),
            ((lat * 1e7).round() as i32, (lon * 1e7).round() as i32)
        );
        assert_eq!((m.vx, m.vy), (0.36, 0.48));
    }

    #[test]
    fn a_heading_that_is_off_the_track_is_learnt_and_taken_off_the_prediction() {
        // A rover on a 10 m circle at 1 m/s (0.1 rad/s, turning right), sampled at 25 Hz,
        // reporting a heading 0.025 rad clockwise of its direction of motion.
        let (radius, speed, bias) = (10.0, 1.0, 0.025);
        let sample = |t: f64| {
            let a = speed / radius * t;
            let heading = a + bias;
            OwnState {
                time: t,
                position: Vector2::new(radius * a.sin(), radius * (1.0 - a.cos())),
                velocity: unit(heading) * speed,
                heading,
                turn_rate: speed / radius,
            }
        };
        let mut b = HeadingBias::default();
        for k in 0..=(30 * 25) {
            let s = sample(f64::from(k) / 25.0);
            b.observe(&s);
            b.observe(&s);
        }
        assert!((b.bias() - bias).abs() < 1e-3, "{}", b.bias());
        // The prediction carries the pose along the track, not along the reported heading.
        let mut enc = StockEncoder {
            heading_bias: b.clone(),
            ..StockEncoder::default()
        };
        let now = sample(30.0);
        assert!((enc.predict(&now, 30.0).heading - (now.heading - bias)).abs() < 1e-3);
        // Standing still or backing up teaches it nothing.
        let before = b.bias();
        for k in 0..100 {
            let t = 31.0 + f64::from(k) / 25.0;
            b.observe(&OwnState {
                time: t,
                position: Vector2::new(-0.5 * (t - 31.0), 0.0),
                velocity: Vector2::new(-0.5, 0.0),
                heading: 0.0,
                turn_rate: 0.0,
            });
        }
        assert_eq!(b.bias(), before);
        enc.heading_bias = HeadingBias::default();
        assert_eq!(enc.predict(&now, 30.0).heading, now.heading);
    }

    #[test]
    fn px4_gets_global_int_position_velocity_and_acceleration_about_home() {
        let mut enc = StockEncoder::default();
        let home = Home::SITL;
        let at = |enc: &mut StockEncoder, landing: f64, target: Vector4<f64>| match enc.encode(
            Autopilot::Px4,
            4,
            landing - 0.4,
            landing,
            target,
            None,
            &home,
        ) {
            Some(MavMessage::SET_POSITION_TARGET_GLOBAL_INT(d)) => d,
            other => panic!("{other:?}"),
        };
        let d = at(&mut enc, 1.0, Vector4::new(100.0, 50.0, 1.0, 0.0));
        assert_eq!(d.type_mask.bits(), 0x0C00);
        assert_eq!(
            d.coordinate_frame as u8, 6,
            "MAV_FRAME_GLOBAL_RELATIVE_ALT_INT"
        );
        assert_eq!((d.target_system, d.target_component), (4, 1));
        // The position is led north (along the velocity) by the braking distance at 1 m/s.
        let lead = Px4Lead::default().distance(1.0);
        let (lat, lon) = home.to_geodetic(100.0 + lead, 50.0);
        assert_eq!(
            (d.lat_int, d.lon_int),
            ((lat * 1e7).round() as i32, (lon * 1e7).round() as i32)
        );
        // 100 m north is about 0.0009 deg of latitude.
        assert!(((f64::from(d.lat_int) * 1e-7 - home.lat()) - 100.0 / 111_000.0).abs() < 2e-5);
        assert_eq!(
            (d.vx, d.vy, d.afx, d.afy),
            (1.0, 0.0, 0.0, 0.0),
            "no acceleration yet"
        );
        // 0.02 s later the velocity grew by 0.01 m/s: 0.5 m/s^2 north.
        let d = at(&mut enc, 1.02, Vector4::new(100.02, 50.0, 1.01, 0.0));
        assert!((f64::from(d.afx) - 0.5).abs() < 1e-4, "{d:?}");
        // A jump is limited.
        let d = at(&mut enc, 1.04, Vector4::new(100.04, 50.0, 3.0, 0.0));
        assert!((f64::from(d.afx) - PX4_ACCEL_LIMIT).abs() < 1e-4, "{d:?}");
        // Ours get no stock message.
        assert!(enc
            .encode(
                Autopilot::Formation,
                2,
                0.0,
                0.4,
                Vector4::zeros(),
                None,
                &home
            )
            .is_none());
    }
}
