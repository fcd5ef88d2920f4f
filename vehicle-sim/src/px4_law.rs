//! The follower law of a stock PX4 differential rover in Offboard, on our unicycle plant
//! ([`crate::ControllerKind::Px4Rover`], `px4-rover`).
//!
//! What the firmware's `rover_differential` module does with an Offboard position setpoint,
//! in its own form (sources in docs/protocol.md, "Sources for the stock autopilots"):
//!
//! 1. Offboard (`DifferentialOffboardMode::offboardControl`): with the position flag set (our
//!    type_mask 0x0C00 sets it) the trajectory setpoint's position alone becomes the rover
//!    position setpoint, start point, cruising speed and arrival speed unset (NaN). The
//!    velocity and acceleration of the setpoint are not used; the velocity branch is taken
//!    only when no position is given.
//! 2. Position control (`DifferentialPosControl::updatePosControl`): the start point is the
//!    vehicle's position whenever a position setpoint arrives, and Offboard publishes one at
//!    every cycle. Beyond `NAV_ACC_RAD` of the target the speed is the most from which the
//!    rover can still brake to a stop at the target
//!    (`math::trajectory::computeMaxSpeedFromDistance` with `RO_JERK_LIM`, `RO_DECEL_LIM`, the
//!    distance and arrival speed 0), capped at `RO_SPEED_LIM`; the bearing is pure pursuit's
//!    (`PurePursuit::calcTargetBearing`), which with the start point at the vehicle is the
//!    bearing to the target in every branch (the path runs through the vehicle). Within
//!    `NAV_ACC_RAD` the speed is 0 and the bearing the current yaw.
//! 3. Velocity control (`DifferentialVelControl`): a state machine spot-turns (speed 0) while
//!    the heading error exceeds `RD_TRANS_DRV_TRN` until it is below `RD_TRANS_TRN_DRV`;
//!    driving, the speed is clamped to `RO_SPEED_LIM` and lowered so that throttle plus the
//!    last speed difference stays within 1. `RoverControl::speedControl`: the setpoint slewed
//!    at `RO_ACCEL_LIM` (at `RO_DECEL_LIM` when below the measured speed), throttle = setpoint
//!    / `RO_MAX_THR_SPEED` (feed-forward) + PI (`RO_SPEED_P`, `_I`, integral and output
//!    limits 1) on the speed error, the PI off and reset at a zero setpoint, in [-1, 1]. The
//!    measured speed is the body-frame ground speed signed by its forward part, zero below
//!    `RO_SPEED_TH`.
//! 4. Attitude control (`DifferentialAttControl`, `RoverControl::attitudeControl`): the
//!    bearing as yaw setpoint, slewed at `RO_YAW_RATE_LIM`, yaw rate = `RO_YAW_P` x heading
//!    error, limited to `RO_YAW_RATE_LIM`.
//! 5. Rate control (`DifferentialRateControl`, `RoverControl::rateControl`): setpoint and
//!    measurement below `RO_YAW_RATE_TH` are zero; the setpoint slewed at `RO_YAW_ACCEL_LIM`
//!    (`RO_YAW_DECEL_LIM` when below the measured rate); speed difference = rate x
//!    `RD_WHEEL_TRACK` / 2 x `RO_YAW_RATE_CORR` / `RO_MAX_THR_SPEED` (feed-forward) + PI
//!    (`RO_YAW_RATE_P`, `_I`, limits 1), the PI off and reset at a zero setpoint, in [-1, 1].
//! 6. Actuators (`DifferentialActControl`): the throttle slewed at `RO_ACCEL_LIM` /
//!    `RO_MAX_THR_SPEED` per second (`RO_DECEL_LIM` when lowering it) from the motors' mean
//!    command (`RoverControl::throttleControl`); the throttle cut so that |throttle| + |speed
//!    difference| <= 1 (yaw first); left = throttle - difference, right = throttle +
//!    difference.
//!
//! Our plant takes a force and a torque, the rover's motors take the two wheel commands.
//! Between them sits the same motor model as the stock Rover law's ([`crate::stock_law`]; ours,
//! the only part that is not the firmware's): each wheel drives towards command x
//! `RO_MAX_THR_SPEED`, so the forward speed towards `V (l + r) / 2` and the turn rate towards
//! `V (r - l) / RD_WHEEL_TRACK`, as DC motors with back-EMF do: `F = (m_hat / T) (v_cmd -
//! v)`, `tau = (I_hat / T) (w_cmd - w)`, `T` = [`MOTOR_TIME_CONSTANT`]. With that map both
//! feed-forwards alone give what they ask for (what `RO_MAX_THR_SPEED` and a correction
//! factor of 1 mean); the true mass and inertia and the disturbance give the PI loops
//! something to reject. The controlled point is the one the vehicle reports as its position
//! (the hand point).
//!
//! Simplified: the law runs at every control step (1 kHz) where the module runs at 100 Hz;
//! forward driving only (Offboard sets no negative cruising speed); the yaw setpoint's slew
//! starts from 0 at arming as the firmware's does.

use crate::input::Input;
use crate::nominal::{NominalParams, Target};
use crate::plant::State;
pub use crate::stock_law::MOTOR_TIME_CONSTANT;
use crate::stock_law::{clamp_unit, motor_input, wrap_pi};
use nalgebra::Vector2;

/// The firmware's parameters, at the values of PX4's differential rover airframe (4009, the
/// Aion R1; the library defaults of the gains are 0, which its sanity checks refuse) except
/// where our vehicle's scale (a 0.2 kg robot driving at 0.2-0.3 m/s) needs other numbers
/// (marked).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4RoverParams {
    /// `NAV_ACC_RAD` [m]: within it the rover stops. 0.02 (ours; the airframe's 0.5 m is
    /// longer than a formation's offsets).
    pub nav_acc_rad: f64,
    /// `RO_SPEED_LIM` [m/s]: 0.5 (ours, as the stock Rover law's `WP_SPEED`; the airframe's
    /// 2 m/s is ten times the paper leader's speed).
    pub speed_limit: f64,
    /// `RO_MAX_THR_SPEED` [m/s], the speed at full throttle: 1.0 (ours, the motor model's,
    /// as the stock Rover law's; the airframe's 2.1).
    pub max_thr_speed: f64,
    /// `RO_ACCEL_LIM` [m/s^2]: 1.0 (ours: the airframe's 5 scaled by 1/5, as its
    /// deceleration and jerk limits; the same as the stock Rover law's `ATC_ACCEL_MAX`).
    pub accel_limit: f64,
    /// `RO_DECEL_LIM` [m/s^2]: 2.0 (ours, the airframe's 10 / 5).
    pub decel_limit: f64,
    /// `RO_JERK_LIM` [m/s^3]: 6.0 (ours, the airframe's 30 / 5).
    pub jerk_limit: f64,
    /// `RO_SPEED_P` [throttle per m/s]: 0.1 (airframe).
    pub speed_p: f64,
    /// `RO_SPEED_I` [throttle per m]: 0.01 (airframe).
    pub speed_i: f64,
    /// `RO_SPEED_TH` [m/s]: measured speeds below it count as 0. 0.01 (ours; the default
    /// 0.1 m/s is half the paper leader's speed).
    pub speed_th: f64,
    /// `RD_TRANS_DRV_TRN` [rad]: heading error from which the rover stops and spot-turns,
    /// 20 deg (airframe).
    pub trans_drv_trn: f64,
    /// `RD_TRANS_TRN_DRV` [rad]: heading error below which it drives again, 10 deg
    /// (airframe).
    pub trans_trn_drv: f64,
    /// `RO_YAW_P` [1/s]: heading error to yaw rate, 5 (airframe).
    pub yaw_p: f64,
    /// `RO_YAW_RATE_LIM` [rad/s]: 180 deg/s (airframe).
    pub yaw_rate_limit: f64,
    /// `RO_YAW_RATE_P` [speed difference per rad/s]: 0.25 (airframe).
    pub yaw_rate_p: f64,
    /// `RO_YAW_RATE_I` [speed difference per rad]: 0.01 (airframe).
    pub yaw_rate_i: f64,
    /// `RO_YAW_ACCEL_LIM` [rad/s^2]: 120 deg/s^2 (airframe).
    pub yaw_accel_limit: f64,
    /// `RO_YAW_DECEL_LIM` [rad/s^2]: 1000 deg/s^2 (airframe).
    pub yaw_decel_limit: f64,
    /// `RO_YAW_RATE_TH` [rad/s]: rates below it count as 0, 3 deg/s (default).
    pub yaw_rate_th: f64,
    /// `RO_YAW_RATE_CORR`: 1.0 (the default; the airframe's 1.43 makes up for its skid
    /// steering, our motor model does not slip).
    pub yaw_rate_corr: f64,
    /// `RD_WHEEL_TRACK` [m]: 0.1 (ours; the airframe's 0.3).
    pub wheel_track: f64,
}

impl Default for Px4RoverParams {
    fn default() -> Self {
        Self {
            nav_acc_rad: 0.02,
            speed_limit: 0.5,
            max_thr_speed: 1.0,
            accel_limit: 1.0,
            decel_limit: 2.0,
            jerk_limit: 6.0,
            speed_p: 0.1,
            speed_i: 0.01,
            speed_th: 0.01,
            trans_drv_trn: 20f64.to_radians(),
            trans_trn_drv: 10f64.to_radians(),
            yaw_p: 5.0,
            yaw_rate_limit: 180f64.to_radians(),
            yaw_rate_p: 0.25,
            yaw_rate_i: 0.01,
            yaw_accel_limit: 120f64.to_radians(),
            yaw_decel_limit: 1000f64.to_radians(),
            yaw_rate_th: 3f64.to_radians(),
            yaw_rate_corr: 1.0,
            wheel_track: 0.1,
        }
    }
}

/// One step's firmware outputs, for tests and logs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Px4Output {
    /// Bearing setpoint of the position controller [rad].
    pub bearing: f64,
    /// Speed setpoint of the position controller [m/s].
    pub speed: f64,
    /// True while the velocity controller spot-turns.
    pub spot_turning: bool,
    /// Yaw rate setpoint of the attitude controller [rad/s].
    pub yaw_rate: f64,
    /// Throttle of the velocity controller in [-1, 1].
    pub throttle: f64,
    /// Normalized speed difference of the rate controller in [-1, 1].
    pub speed_diff: f64,
    /// Left and right wheel commands in [-1, 1].
    pub motors: [f64; 2],
}

/// The PX4 differential rover law with its integrators and slew limiters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4RoverLaw {
    /// The firmware's parameters.
    pub params: Px4RoverParams,
    /// What the motor model assumes of the plant (mass, inertia).
    pub nominal: NominalParams,
    spot_turning: bool,
    adjusted_speed: f64,
    speed_integral: f64,
    adjusted_yaw: f64,
    adjusted_rate: f64,
    rate_integral: f64,
    adjusted_throttle: f64,
    /// The last step's outputs.
    pub last: Px4Output,
}

/// `math::trajectory::computeMaxSpeedFromDistance`: the most speed from which a stop at
/// `final_speed` is still possible within `distance`, under `accel` with a `2 accel / jerk`
/// ramp.
pub fn max_speed_from_distance(jerk: f64, accel: f64, distance: f64, final_speed: f64) -> f64 {
    let b = 4.0 * accel * accel / jerk;
    let c = -2.0 * accel * distance - final_speed * final_speed;
    let max_speed = 0.5 * (-b + (b * b - 4.0 * c).sqrt());
    max_speed.max(final_speed)
}

/// A slew limiter's step (`SlewRate::update`): `state` moves towards `target` by at most
/// `rate dt`, then is set to `target` when it was already closer to the measurement
/// `current` than the limited value (the firmware's reinitialisation).
pub(crate) fn slew(state: f64, target: f64, current: f64, rate: f64, dt: f64) -> f64 {
    let step = rate * dt;
    let next = state + (target - state).clamp(-step, step);
    if (next - current).abs() > (target - current).abs() {
        target
    } else {
        next
    }
}

/// [`slew`] for a yaw setpoint: the sum and the differences wrapped to [-pi, pi].
pub(crate) fn slew_yaw(state: f64, target: f64, current: f64, rate: f64, dt: f64) -> f64 {
    let step = rate * dt;
    let next = wrap_pi(state + wrap_pi(target - state).clamp(-step, step));
    if wrap_pi(next - current).abs() > wrap_pi(target - current).abs() {
        target
    } else {
        next
    }
}

/// The firmware's slew limit: `accel` when the magnitude grows, `decel` when it shrinks.
pub(crate) fn limit(growing: bool, accel: f64, decel: f64) -> f64 {
    if growing {
        accel
    } else {
        decel
    }
}

/// A PI step of PX4's `PID` (no derivative, integral and output limited to 1): the output
/// from the integral before this step's error is added.
pub(crate) fn pi(integral: &mut f64, p: f64, i: f64, err: f64, dt: f64) -> f64 {
    let out = p * err + *integral;
    let next = *integral + i * err * dt;
    if next.is_finite() {
        *integral = next.clamp(-1.0, 1.0);
    }
    out.clamp(-1.0, 1.0)
}

impl Px4RoverLaw {
    /// The law at the parameters of [`Px4RoverParams::default`] for a plant of these nominal
    /// parameters.
    pub fn new(nominal: NominalParams) -> Self {
        Self {
            params: Px4RoverParams::default(),
            nominal,
            spot_turning: false,
            adjusted_speed: 0.0,
            speed_integral: 0.0,
            adjusted_yaw: 0.0,
            adjusted_rate: 0.0,
            rate_integral: 0.0,
            adjusted_throttle: 0.0,
            last: Px4Output::default(),
        }
    }

    /// Clears the integrators and slew limiters (disarmed).
    pub fn reset(&mut self) {
        *self = Self {
            params: self.params,
            ..Self::new(self.nominal)
        };
    }

    /// The position controller: speed and bearing setpoints for the target position
    /// `target[0..2]` from state `x` (the target's velocity is not used).
    pub fn speed_and_bearing(&self, x: &State, target: &Target) -> (f64, f64) {
        let p = &self.params;
        let to_target = Vector2::new(target[0], target[1]) - x.position();
        let distance = to_target.norm();
        if !distance.is_finite() || distance <= p.nav_acc_rad {
            return (0.0, x.th);
        }
        let speed =
            max_speed_from_distance(p.jerk_limit, p.decel_limit, distance, 0.0).min(p.speed_limit);
        (speed, to_target.y.atan2(to_target.x))
    }

    /// One control step of length `dt`: the force and torque for `target` from state `x`.
    pub fn step(&mut self, x: &State, target: &Target, dt: f64) -> Input {
        let p = self.params;
        let (speed, bearing) = self.speed_and_bearing(x, target);
        let yaw = wrap_pi(x.th);

        // Velocity control: spot turning, the feasible speed, the speed controller.
        let heading_error = wrap_pi(bearing - yaw).abs();
        if !self.spot_turning && heading_error > p.trans_drv_trn {
            self.spot_turning = true;
        } else if self.spot_turning && heading_error < p.trans_trn_drv {
            self.spot_turning = false;
        }
        let mut speed_sp = 0.0;
        if !self.spot_turning {
            speed_sp = speed.clamp(-p.speed_limit, p.speed_limit);
            let normalized = speed_sp / p.max_thr_speed;
            let room = 1.0 - self.last.speed_diff.abs();
            if normalized.abs() > room {
                speed_sp = normalized.signum() * room * p.max_thr_speed;
            }
        }
        let hand_v = x.hand_velocity(self.nominal.hand);
        let measured = if hand_v.norm() > p.speed_th {
            x.v.signum() * hand_v.norm()
        } else {
            0.0
        };
        let throttle = self.speed_control(speed_sp, measured, dt);

        // Attitude control: the yaw setpoint slewed, P to a yaw rate.
        self.adjusted_yaw = slew_yaw(self.adjusted_yaw, bearing, yaw, p.yaw_rate_limit, dt);
        let yaw_rate =
            (p.yaw_p * wrap_pi(self.adjusted_yaw - yaw)).clamp(-p.yaw_rate_limit, p.yaw_rate_limit);

        // Rate control.
        let speed_diff = self.rate_control(yaw_rate, x.w, dt);

        // Actuators: throttle slew from the motors' mean, yaw first, mixing.
        let current = 0.5 * (self.last.motors[0] + self.last.motors[1]);
        let rate =
            limit(throttle.abs() > current.abs(), p.accel_limit, p.decel_limit) / p.max_thr_speed;
        self.adjusted_throttle = slew(self.adjusted_throttle, throttle, current, rate, dt);
        let mut thr = self.adjusted_throttle;
        let excess = thr.abs() + speed_diff.abs() - 1.0;
        if excess > 0.0 {
            thr -= thr.signum() * excess;
        }
        let motors = [thr - speed_diff, thr + speed_diff];
        self.last = Px4Output {
            bearing,
            speed,
            spot_turning: self.spot_turning,
            yaw_rate,
            throttle,
            speed_diff,
            motors,
        };
        self.motors(motors, x)
    }

    /// `RoverControl::speedControl`: the throttle for a speed setpoint at measured speed
    /// `measured`.
    fn speed_control(&mut self, setpoint: f64, measured: f64, dt: f64) -> f64 {
        let p = self.params;
        let growing = setpoint.abs() >= measured.abs();
        let rate = limit(growing, p.accel_limit, p.decel_limit);
        self.adjusted_speed = slew(self.adjusted_speed, setpoint, measured, rate, dt);
        let mut out = self.adjusted_speed / p.max_thr_speed;
        if self.adjusted_speed.abs() > f64::EPSILON {
            let err = self.adjusted_speed - measured;
            out += pi(&mut self.speed_integral, p.speed_p, p.speed_i, err, dt);
        } else {
            self.speed_integral = 0.0;
        }
        clamp_unit(out)
    }

    /// `RoverControl::rateControl` with the rate controller's thresholds: the normalized
    /// speed difference for a yaw rate setpoint at measured rate `w`.
    fn rate_control(&mut self, setpoint: f64, w: f64, dt: f64) -> f64 {
        let p = self.params;
        let measured = if w.abs() > p.yaw_rate_th { w } else { 0.0 };
        let setpoint = if setpoint.abs() > p.yaw_rate_th {
            setpoint
        } else {
            0.0
        };
        let growing = setpoint.abs() >= measured.abs();
        let rate = limit(growing, p.yaw_accel_limit, p.yaw_decel_limit);
        self.adjusted_rate = slew(self.adjusted_rate, setpoint, measured, rate, dt);
        let mut out = self.adjusted_rate * p.wheel_track / 2.0 * p.yaw_rate_corr / p.max_thr_speed;
        if self.adjusted_rate.abs() > f64::EPSILON {
            let err = self.adjusted_rate - measured;
            out += pi(&mut self.rate_integral, p.yaw_rate_p, p.yaw_rate_i, err, dt);
        } else {
            self.rate_integral = 0.0;
        }
        clamp_unit(out)
    }

    /// The motor model: force and torque driving speed and turn rate towards what the wheel
    /// commands ask for.
    fn motors(&self, [left, right]: [f64; 2], x: &State) -> Input {
        let p = self.params;
        let v_cmd = 0.5 * (left + right) * p.max_thr_speed;
        let w_cmd = (right - left) * p.max_thr_speed / p.wheel_track;
        motor_input(&self.nominal, v_cmd, w_cmd, x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{PlantParams, Unicycle};
    use crate::stock_law::testing::{self, non_finite_target};
    use crate::Disturbance;
    use nalgebra::Vector4;

    /// [`testing::circle_run`] with this law, its wheel commands checked within [-1, 1] at
    /// every step.
    fn circle_run(plant: PlantParams, dist: &Disturbance, t_end: f64) -> (f64, f64) {
        let mut law = Px4RoverLaw::new(NominalParams::default());
        testing::circle_run(plant, dist, t_end, |x, target, dt| {
            let input = law.step(x, target, dt);
            assert!(law.last.motors.iter().all(|m| m.abs() <= 1.0 + 1e-12));
            input
        })
    }

    /// The distance behind a target moving at `v` at which the braking curve asks for `v`.
    fn lag(p: &Px4RoverParams, v: f64) -> f64 {
        let b = 4.0 * p.decel_limit * p.decel_limit / p.jerk_limit;
        (v * v + b * v) / (2.0 * p.decel_limit)
    }

    #[test]
    fn follows_a_moving_target_behind_it_on_the_nominal_plant() {
        let nominal = NominalParams::default();
        let plant = nominal.exact_plant();
        // Position alone: the rover drives at the speed of its braking curve, so it settles
        // where that speed is the target's, 0.143 m behind at 0.2 m/s (RO_DECEL_LIM 2,
        // RO_JERK_LIM 6). The error is that lag less the chord's shortening on the 1 m circle
        // (measured: 0.1413 m, mean and largest alike).
        let expected = lag(&Px4RoverParams::default(), 0.2);
        assert!((expected - 0.1433).abs() < 1e-3, "{expected}");
        let (mean, worst) = circle_run(plant, &Disturbance::Zero, 60.0);
        assert!((mean - expected).abs() < 0.005, "mean {mean} vs {expected}");
        assert!(worst < expected + 0.005, "worst {worst}");
    }

    #[test]
    fn holds_the_circle_on_the_true_plant_with_the_paper_disturbance() {
        // The PI loops make up for the true mass and inertia and the disturbance: the mean is
        // the nominal plant's, the largest error 5 mm more (measured 0.1413 m, 0.1463 m).
        let expected = lag(&Px4RoverParams::default(), 0.2);
        let (mean, worst) = circle_run(PlantParams::default(), &Disturbance::paper(1), 60.0);
        assert!((mean - expected).abs() < 0.01, "mean {mean} vs {expected}");
        assert!(worst < expected + 0.015, "worst {worst}");
    }

    #[test]
    fn the_target_velocity_is_not_used() {
        let x = State {
            x: 0.1,
            y: 0.2,
            th: 0.3,
            v: 0.1,
            w: 0.2,
        };
        let mut a = Px4RoverLaw::new(NominalParams::default());
        let mut b = a;
        let ua = a.step(&x, &Vector4::new(1.0, 1.0, 0.0, 0.0), 1e-3);
        let ub = b.step(&x, &Vector4::new(1.0, 1.0, -3.0, 5.0), 1e-3);
        assert_eq!(ua, ub);
    }

    #[test]
    fn limits_are_the_firmwares() {
        let p = Px4RoverParams::default();
        let mut law = Px4RoverLaw::new(NominalParams::default());
        let dt = 1e-3;
        // A target far ahead: the speed is capped at RO_SPEED_LIM, the speed setpoint ramps
        // at RO_ACCEL_LIM.
        let x = State::default();
        let far = Vector4::new(100.0, 0.0, 0.0, 0.0);
        assert_eq!(law.speed_and_bearing(&x, &far), (p.speed_limit, 0.0));
        law.step(&x, &far, dt);
        assert!((law.adjusted_speed - p.accel_limit * dt).abs() < 1e-12);
        // Within NAV_ACC_RAD: stop, bearing the current yaw.
        let near = Vector4::new(0.5 * p.nav_acc_rad, 0.0, 0.0, 0.0);
        let facing = State {
            th: 0.7,
            ..State::default()
        };
        assert_eq!(law.speed_and_bearing(&facing, &near), (0.0, 0.7));
        // A target behind (the vehicle held still): spot turn (speed 0); the yaw setpoint
        // slews at RO_YAW_RATE_LIM, so after 1 s the yaw rate setpoint is at its limit while
        // the rate controller's setpoint still ramps at RO_YAW_ACCEL_LIM.
        law.reset();
        let behind = Vector4::new(-1.0, 0.01, 0.0, 0.0);
        law.step(&x, &behind, dt);
        assert!(law.last.spot_turning);
        assert_eq!(law.adjusted_speed, 0.0);
        assert!((law.adjusted_yaw - p.yaw_rate_limit * dt).abs() < 1e-12);
        for _ in 0..1000 {
            law.step(&x, &behind, dt);
        }
        assert!((law.last.yaw_rate - p.yaw_rate_limit).abs() < 1e-9);
        let before = law.adjusted_rate;
        assert!(before > 0.0 && before < p.yaw_accel_limit * 1.001);
        law.step(&x, &behind, dt);
        assert!((law.adjusted_rate - before - p.yaw_accel_limit * dt).abs() < 1e-12);
        assert!(law.last.motors.iter().all(|m| m.abs() <= 1.0));
        law.reset();
        assert_eq!(law.adjusted_rate, 0.0);
        assert_eq!(law.rate_integral, 0.0);
        assert!(!law.spot_turning);
    }

    #[test]
    fn spot_turns_then_drives_to_a_target_behind() {
        let nominal = NominalParams::default();
        let u = Unicycle::new(nominal.exact_plant());
        let mut law = Px4RoverLaw::new(nominal);
        let mut x = State::default();
        let target = Vector4::new(-1.0, 0.0, 0.0, 0.0);
        let dt = 1e-3;
        let mut turned = false;
        for k in 0..20_000 {
            let input = law.step(&x, &target, dt);
            x = u.rk4_step(&x, input, &Disturbance::Zero, k as f64 * dt, dt);
            turned |= law.last.spot_turning;
        }
        assert!(turned);
        let e = (x.position() - Vector2::new(-1.0, 0.0)).norm();
        assert!(e <= law.params.nav_acc_rad + 0.01, "stopped {e} from it");
        assert!(x.v.abs() < 0.01, "speed {}", x.v);
    }

    #[test]
    fn non_finite_targets_give_finite_inputs() {
        let mut law = Px4RoverLaw::new(NominalParams::default());
        let u = law.step(&State::default(), &non_finite_target(), 1e-3);
        assert!(u.force.is_finite() && u.torque.is_finite());
    }
}
