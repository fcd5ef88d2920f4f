//! What a stock PX4 Ackermann rover in Offboard (and in Hold) does with a position setpoint,
//! on our unicycle plant: the law of `vehicle-sim --autopilot px4`, so that the network world
//! predicts PX4's SIH Ackermann rover (airframe 10045, `10045_sihsim_rover_ackermann`).
//!
//! The firmware's `rover_ackermann` module, file by file (PX4 main 02e73e3b6f), at 100 Hz
//! (`RoverAckermann::init`, 10 ms):
//!
//! 1. Offboard (`AckermannOffboardMode::offboardControl`): with the position flag set (our
//!    type_mask 0x0C00 sets it) the trajectory setpoint's position alone becomes the rover
//!    position setpoint, start point, cruising speed and arrival speed unset. The velocity and
//!    acceleration are not used.
//! 2. Position control (`AckermannPosControl::updatePosControl`): start point = the vehicle,
//!    cruising speed `RO_SPEED_LIM`, arrival speed 0. Beyond the acceptance radius the speed is
//!    `computeMaxSpeedFromDistance(RO_JERK_LIM, RO_DECEL_LIM, distance, 0)` capped at the
//!    cruising speed; the bearing is pure pursuit's, which with the path starting at the
//!    vehicle is the bearing to the target; with `RO_SPEED_RED` the speed is limited to
//!    `RO_MAX_THR_SPEED (1 - RO_SPEED_RED course error / pi)`, at least the speed at which the
//!    steering reaches `RO_YAW_RATE_LIM`. Within the acceptance radius: speed 0, yaw held. The
//!    acceptance radius comes from `position_controller_status`, which only the Auto modes
//!    publish (`AckermannAutoMode::updateAcceptanceRadius`: `NAV_ACC_RAD` for a loiter point):
//!    0 until an Auto mode (Hold) ran armed, `NAV_ACC_RAD` from then on, Offboard included
//!    (measured: after HOLD then OFFBOARD the SIH rover goes stop-and-go behind its target).
//! 3. Speed control (`AckermannSpeedControl`, `RoverControl::speedControl`): the setpoint
//!    clamped to `RO_SPEED_LIM`, slewed at `RO_ACCEL_LIM` (at `RO_DECEL_LIM` when below the
//!    measured speed) with its reinitialisation; throttle = slewed / `RO_MAX_THR_SPEED` + PI
//!    (`RO_SPEED_P`, `_I`, limits 1), the PI reset at a zero setpoint. The measured speed is
//!    the body-frame ground speed signed by its forward part, 0 below `RO_SPEED_TH`.
//! 4. Attitude control (`AckermannAttControl`, `RoverControl::attitudeControl`): the yaw
//!    setpoint slewed at the smaller of `RO_YAW_RATE_LIM` and what the steering can give at
//!    the speed the throttle stands for (`|motor| RO_MAX_THR_SPEED tan(RA_MAX_STR_ANG) /
//!    RA_WHEEL_BASE`; no slew at 0), yaw rate = `RO_YAW_P` x heading error, limited to
//!    `RO_YAW_RATE_LIM`.
//! 5. Rate control (`AckermannRateControl`): with the throttle's speed (`motor x
//!    RO_MAX_THR_SPEED`, 0 below `RO_SPEED_TH`) non-zero: the rate setpoint limited to what the
//!    steering can give at that speed, slewed at `RO_YAW_ACCEL_LIM` (forced to the measured
//!    rate when farther from it than the setpoint), steering = `atan(rate x RA_WHEEL_BASE /
//!    speed) x RO_YAW_RATE_CORR`, plus PI on the rate error (`RO_YAW_RATE_P`, `_I`, limits 1)
//!    when driving forwards; normalised by `RA_MAX_STR_ANG`. At zero speed: steering 0, the
//!    integral reset. Rates below `RO_YAW_RATE_TH` count as 0.
//! 6. Actuators (`AckermannActControl`, `RoverControl::throttleControl`): the motor command
//!    slewed at `RO_ACCEL_LIM / RO_MAX_THR_SPEED` per second (`RO_DECEL_LIM` when lowering it),
//!    the servo at `RA_STR_RATE_LIM / RA_MAX_STR_ANG`.
//!
//! The vehicle under it is the SIH's Ackermann rover (`Sih::generate_rover_ackermann_dynamics`,
//! [`SihRover`]): each actuator through a first-order lag (`SIH_T_TAU` 0.05 s), throttle force
//! 400 N x throttle on 20 kg, static friction (it cannot start below 0.245 throttle, a speed
//! command of 0.78 m/s), rolling friction and a second-order drag per north and east axis
//! (`SIH_KDV` 50), the bicycle model's yaw acceleration with a cornering stiffness of
//! 500 N/rad, an angular damper (`SIH_KDW` 10). Its throttle is a force, not a speed: the
//! firmware's feed-forward (speed / `RO_MAX_THR_SPEED`) with the airframe's tiny PI gains
//! (0.001) holds 0.567 m/s for a 0.6 m/s setpoint. On our plant this is an acceleration the
//! plant is given through its nominal mass and inertia (force = m_hat a, torque = I_hat
//! psi_dd), exact on a plant whose true parameters are the nominal ones; the unicycle does
//! not slip sideways (the SIH's lateral tyre force is left out), and its turn rate is what the
//! bicycle model's yaw dynamics give, limited by the steering as `v tan(RA_MAX_STR_ANG) /
//! RA_WHEEL_BASE` is.
//!
//! Why a law of the profile and not a fifth controller of `gcs simulate`: the controllers
//! there (`sta`, `implicit-sta`, `stock-rover`, `px4-rover`) are compared on the paper's robot
//! at the paper's scale (0.2 kg, 0.2 m/s, differential drive), each with limits scaled to it.
//! This one is a particular vehicle, the 20 kg SIH rover at 3 m/s limits with its own
//! physics in place of a motor model, and means something only as that vehicle: it is what
//! `--autopilot px4` drives with, as `--autopilot ardupilot-rover` drives with the SITL skid
//! rover's parameters, and `px4-rover` stays the differential law it was.

use crate::input::Input;
use crate::nominal::{NominalParams, Target};
use crate::plant::State;
use crate::px4_law::{limit, max_speed_from_distance, pi, slew, slew_yaw};
use crate::stock_law::{clamp_unit, wrap_pi};
use nalgebra::Vector2;

/// The firmware's parameters, airframe 10045's values (`10045_sihsim_rover_ackermann`, on top
/// of `rovercontrol_params.c`'s and `rover_ackermann/module.yaml`'s defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4AckermannParams {
    /// `NAV_ACC_RAD` [m]: the acceptance radius once an Auto mode ran, 0.5.
    pub nav_acc_rad: f64,
    /// `RO_SPEED_LIM` [m/s]: 3.
    pub speed_limit: f64,
    /// `RO_MAX_THR_SPEED` [m/s]: 3.2.
    pub max_thr_speed: f64,
    /// `RO_ACCEL_LIM` [m/s^2]: 3.
    pub accel_limit: f64,
    /// `RO_DECEL_LIM` [m/s^2]: 3.
    pub decel_limit: f64,
    /// `RO_JERK_LIM` [m/s^3]: 10.
    pub jerk_limit: f64,
    /// `RO_SPEED_P`: 0.001.
    pub speed_p: f64,
    /// `RO_SPEED_I`: 0.001.
    pub speed_i: f64,
    /// `RO_SPEED_TH` [m/s]: 0.1 (default).
    pub speed_th: f64,
    /// `RO_SPEED_RED`: 1.
    pub speed_red: f64,
    /// `RO_YAW_P` [1/s]: 5.
    pub yaw_p: f64,
    /// `RO_YAW_RATE_LIM` [rad/s]: 180 deg/s.
    pub yaw_rate_limit: f64,
    /// `RO_YAW_RATE_P`: 0.25.
    pub yaw_rate_p: f64,
    /// `RO_YAW_RATE_I`: 0.01.
    pub yaw_rate_i: f64,
    /// `RO_YAW_ACCEL_LIM` [rad/s^2]: 400 deg/s^2.
    pub yaw_accel_limit: f64,
    /// `RO_YAW_RATE_TH` [rad/s]: 3 deg/s (default).
    pub yaw_rate_th: f64,
    /// `RO_YAW_RATE_CORR`: 1.
    pub yaw_rate_corr: f64,
    /// `RA_WHEEL_BASE` [m]: 0.321.
    pub wheel_base: f64,
    /// `RA_MAX_STR_ANG` [rad]: 0.5236 (30 deg).
    pub max_steer: f64,
    /// `RA_STR_RATE_LIM` [rad/s]: 360 deg/s.
    pub steer_rate_limit: f64,
    /// The module's period [s]: 10 ms.
    pub period: f64,
}

impl Default for Px4AckermannParams {
    fn default() -> Self {
        Self {
            nav_acc_rad: 0.5,
            speed_limit: 3.0,
            max_thr_speed: 3.2,
            accel_limit: 3.0,
            decel_limit: 3.0,
            jerk_limit: 10.0,
            speed_p: 0.001,
            speed_i: 0.001,
            speed_th: 0.1,
            speed_red: 1.0,
            yaw_p: 5.0,
            yaw_rate_limit: 180f64.to_radians(),
            yaw_rate_p: 0.25,
            yaw_rate_i: 0.01,
            yaw_accel_limit: 400f64.to_radians(),
            yaw_rate_th: 3f64.to_radians(),
            yaw_rate_corr: 1.0,
            wheel_base: 0.321,
            max_steer: std::f64::consts::FRAC_PI_6, // the parameter reads 0.5236
            steer_rate_limit: 360f64.to_radians(),
            period: 0.01,
        }
    }
}

/// The SIH's Ackermann rover (`Sih::generate_rover_ackermann_dynamics` and the airframe's
/// `SIH_*`): what its actuators do to it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SihRover {
    /// `SIH_MASS` [kg]: 20.
    pub mass: f64,
    /// `SIH_IZZ` [kg m^2]: 2.0833.
    pub izz: f64,
    /// `MAX_THROTTLE_FORCE` [N]: 400.
    pub throttle_force: f64,
    /// `MAX_STEER_ANGLE` [rad]: 30 deg.
    pub max_steer: f64,
    /// `WHEEL_BASE` [m]: 0.321.
    pub wheel_base: f64,
    /// `C`, cornering stiffness [N/rad]: 500.
    pub cornering: f64,
    /// `MU_S`, `MU_K`, `MU_R`: 0.5, 0.4, 0.3.
    pub mu: [f64; 3],
    /// `SIH_KDV` [N s^2/m^2]: second-order drag per axis, 50.
    pub kdv: f64,
    /// `SIH_KDW` [N m s]: angular damper, 10.
    pub kdw: f64,
    /// `SIH_T_TAU` [s]: the actuators' first-order lag, 0.05.
    pub actuator_tau: f64,
}

impl Default for SihRover {
    fn default() -> Self {
        Self {
            mass: 20.0,
            izz: 2.0833,
            throttle_force: 400.0,
            max_steer: 30f64.to_radians(),
            wheel_base: 0.321,
            cornering: 500.0,
            mu: [0.5, 0.4, 0.3],
            kdv: 50.0,
            kdw: 10.0,
            actuator_tau: 0.05,
        }
    }
}

/// Below this speed the SIH's rover is held by static friction [m/s].
const STATIC_THRESHOLD: f64 = 0.01;
/// Below this speed (and above the static one) kinetic friction [m/s]; above, rolling.
const ROLLING_THRESHOLD: f64 = 0.05;
const G: f64 = 9.81;

impl SihRover {
    /// Forward acceleration [m/s^2] and yaw acceleration [rad/s^2] of the SIH rover at state
    /// `x` for throttle and steering `[throttle, steering]` in [-1, 1] (after the actuator
    /// lag), over a step of `dt`.
    pub fn accelerations(&self, x: &State, [throttle, steering]: [f64; 2], dt: f64) -> (f64, f64) {
        let v = x.v;
        let w = x.w;
        let delta = self.max_steer * steering;
        let fx = self.throttle_force * throttle;
        let speed = v.abs();
        let weight = self.mass * G;
        let accel = if speed < STATIC_THRESHOLD {
            let hold = fx.abs().min(self.mu[0] * weight);
            (fx - fx.signum() * hold) / self.mass
        } else if speed < ROLLING_THRESHOLD {
            if fx.abs() > f64::EPSILON {
                (fx - v.signum() * self.mu[1] * weight) / self.mass
            } else {
                -v / dt.max(1e-6)
            }
        } else {
            let (s, c) = x.th.sin_cos();
            let (vn, ve) = (v * c, v * s);
            // Drag per north and east axis, then its part along the heading.
            let drag = self.kdv * (vn * vn.abs() * c + ve * ve.abs() * s);
            (fx - v.signum() * self.mu[2] * weight - drag) / self.mass
        };
        let mut yaw_accel = -self.kdw * w / self.izz;
        if speed > ROLLING_THRESHOLD {
            let l = self.wheel_base;
            yaw_accel +=
                (l * self.cornering * delta - self.cornering * l * l * w / speed) / self.izz;
        }
        let ok = |a: f64| if a.is_finite() { a } else { 0.0 };
        (ok(accel), ok(yaw_accel))
    }
}

/// One firmware cycle's outputs, for tests and logs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Px4AckermannOutput {
    /// Speed setpoint of the position controller [m/s].
    pub speed: f64,
    /// Yaw setpoint of the position controller [rad].
    pub yaw: f64,
    /// Yaw rate setpoint of the attitude controller [rad/s].
    pub yaw_rate: f64,
    /// Throttle of the speed controller in [-1, 1].
    pub throttle: f64,
    /// Normalised steering of the rate controller in [-1, 1].
    pub steering: f64,
    /// The motor command sent (after its slew) in [-1, 1].
    pub motor: f64,
    /// The servo command sent (after its slew) in [-1, 1].
    pub servo: f64,
}

/// The PX4 Ackermann rover law on the SIH rover, with its integrators, slew limiters and
/// actuator lags.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4AckermannLaw {
    /// The firmware's parameters.
    pub params: Px4AckermannParams,
    /// The vehicle it drives.
    pub rover: SihRover,
    /// What the plant is taken to be (mass, inertia) to turn accelerations into its inputs.
    pub nominal: NominalParams,
    adjusted_speed: f64,
    speed_integral: f64,
    adjusted_yaw: f64,
    adjusted_rate: f64,
    rate_integral: f64,
    /// Acceptance radius in force [m]: 0 until an Auto mode ran.
    acceptance_radius: f64,
    /// Holding (AUTO.LOITER): the target is the hold point, the acceptance radius NAV_ACC_RAD.
    holding: bool,
    /// Time since the last firmware cycle [s]; None before the first.
    since_cycle: Option<f64>,
    /// The actuators after the SIH's lag: throttle, steering.
    actuators: [f64; 2],
    /// The last cycle's outputs.
    pub last: Px4AckermannOutput,
    /// How far clockwise of the truth its estimator puts its heading [rad]: the law steers
    /// by that heading.
    pub heading_error: f64,
}

impl Px4AckermannLaw {
    /// The law at airframe 10045's parameters for a plant of these nominal parameters.
    pub fn new(nominal: NominalParams) -> Self {
        Self {
            params: Px4AckermannParams::default(),
            rover: SihRover::default(),
            nominal,
            adjusted_speed: 0.0,
            speed_integral: 0.0,
            adjusted_yaw: 0.0,
            adjusted_rate: 0.0,
            rate_integral: 0.0,
            acceptance_radius: 0.0,
            holding: false,
            since_cycle: None,
            actuators: [0.0; 2],
            last: Px4AckermannOutput::default(),
            heading_error: 0.0,
        }
    }

    /// Disarmed: controllers reset and the vehicle stopped (`RoverAckermann::reset`,
    /// `stopVehicle`); the acceptance radius an Auto mode set stays.
    pub fn reset(&mut self) {
        let keep = (self.acceptance_radius, self.holding);
        *self = Self {
            params: self.params,
            rover: self.rover,
            ..Self::new(self.nominal)
        };
        (self.acceptance_radius, self.holding) = keep;
    }

    /// Whether the vehicle is in an Auto mode (Hold, Return) rather than Offboard: from the
    /// first armed cycle in one, the acceptance radius is `NAV_ACC_RAD`, in every mode after.
    pub fn set_auto(&mut self, auto: bool) {
        self.holding = auto;
    }

    /// The acceptance radius in force [m].
    pub fn acceptance_radius(&self) -> f64 {
        self.acceptance_radius
    }

    /// The position controller: speed and yaw setpoints for the target position
    /// `target[0..2]` from state `x`.
    pub fn speed_and_yaw(&self, x: &State, target: &Target) -> (f64, f64) {
        let p = &self.params;
        let yaw = wrap_pi(x.th);
        let to_target = Vector2::new(target[0], target[1]) - x.position();
        let distance = to_target.norm();
        if !distance.is_finite() || distance <= self.acceptance_radius {
            return (0.0, yaw);
        }
        let mut speed = p.speed_limit;
        if p.decel_limit > f64::EPSILON && p.jerk_limit > f64::EPSILON {
            speed = max_speed_from_distance(p.jerk_limit, p.decel_limit, distance, 0.0).min(speed);
        }
        let bearing = to_target.y.atan2(to_target.x);
        if p.speed_red > f64::EPSILON {
            let course_error = wrap_pi(bearing - yaw).abs();
            let reduction = (p.speed_red * course_error / std::f64::consts::PI).clamp(0.0, 1.0);
            let min_speed = p.wheel_base * p.yaw_rate_limit / p.max_steer.tan();
            let max_speed = (p.max_thr_speed * (1.0 - reduction)).clamp(min_speed, p.max_thr_speed);
            speed = speed.clamp(-max_speed, max_speed);
        }
        (speed, bearing)
    }

    /// One control step of length `dt`: the force and torque for `target` from state `x`. The
    /// firmware runs once per [`Px4AckermannParams::period`]; the actuators' lag and the
    /// vehicle's response at every step.
    pub fn step(&mut self, x: &State, target: &Target, dt: f64) -> Input {
        let period = self.params.period;
        let due = self.since_cycle.is_none_or(|s| s + dt > period - 1e-9);
        if due {
            let cycle = self
                .since_cycle
                .map_or(period, |s| (s + dt).clamp(1e-3, period));
            self.since_cycle = Some(0.0);
            self.cycle(x, target, cycle);
        } else if let Some(s) = &mut self.since_cycle {
            *s += dt;
        }
        let k = (dt / self.rover.actuator_tau).min(1.0);
        let cmd = [self.last.motor, self.last.servo];
        for (a, c) in self.actuators.iter_mut().zip(cmd) {
            *a += k * (c - *a);
        }
        let (accel, yaw_accel) = self.rover.accelerations(x, self.actuators, dt);
        let input = Input {
            force: self.nominal.mass * accel,
            torque: self.nominal.inertia * yaw_accel,
        };
        if input.force.is_finite() && input.torque.is_finite() {
            input
        } else {
            Input::default()
        }
    }

    /// One firmware cycle of length `dt`.
    fn cycle(&mut self, x: &State, target: &Target, dt: f64) {
        let p = self.params;
        let estimated = State {
            th: x.th + self.heading_error,
            ..*x
        };
        let x = &estimated;
        if self.holding {
            self.acceptance_radius = p.nav_acc_rad;
        }
        let (speed_sp, yaw_sp) = self.speed_and_yaw(x, target);
        let yaw = wrap_pi(x.th);

        // Speed control, on the body-frame ground speed.
        let hv = x.hand_velocity(self.nominal.hand);
        let forward = hv.x * x.th.cos() + hv.y * x.th.sin();
        let measured = if hv.norm() > p.speed_th {
            forward.signum() * hv.norm()
        } else {
            0.0
        };
        let throttle =
            self.speed_control(speed_sp.clamp(-p.speed_limit, p.speed_limit), measured, dt);

        // Attitude control: the speed the motor command stands for bounds the yaw slew.
        let motor_speed = self.last.motor * p.max_thr_speed;
        let possible = motor_speed.abs() * p.max_steer.tan() / p.wheel_base;
        let slew_rate = possible.min(p.yaw_rate_limit);
        if slew_rate > f64::EPSILON {
            self.adjusted_yaw = slew_yaw(self.adjusted_yaw, yaw_sp, yaw, slew_rate, dt);
        } else {
            self.adjusted_yaw = yaw_sp;
        }
        let yaw_rate =
            (p.yaw_p * wrap_pi(self.adjusted_yaw - yaw)).clamp(-p.yaw_rate_limit, p.yaw_rate_limit);

        // Rate control.
        let steering = self.rate_control(yaw_rate, x.w, motor_speed, dt);

        // Actuators: the motor and servo commands slewed.
        let current = self.last.motor;
        let rate =
            limit(throttle.abs() > current.abs(), p.accel_limit, p.decel_limit) / p.max_thr_speed;
        let motor = slew_to(current, throttle, rate * dt);
        let servo_rate = p.steer_rate_limit / p.max_steer;
        let servo = slew_to(self.last.servo, steering, servo_rate * dt);
        self.last = Px4AckermannOutput {
            speed: speed_sp,
            yaw: yaw_sp,
            yaw_rate,
            throttle,
            steering,
            motor,
            servo,
        };
    }

    /// `RoverControl::speedControl`: the throttle for a speed setpoint at measured speed
    /// `measured`.
    fn speed_control(&mut self, setpoint: f64, measured: f64, dt: f64) -> f64 {
        let p = self.params;
        let growing = setpoint.abs() >= measured.abs();
        let rate = limit(growing, p.accel_limit, p.decel_limit);
        self.adjusted_speed = slew(self.adjusted_speed, setpoint, measured, rate, dt);
        let mut out = (self.adjusted_speed / p.max_thr_speed).clamp(-1.0, 1.0);
        if self.adjusted_speed.abs() > f64::EPSILON {
            let err = self.adjusted_speed - measured;
            out += pi(&mut self.speed_integral, p.speed_p, p.speed_i, err, dt);
        } else {
            self.speed_integral = 0.0;
        }
        clamp_unit(out)
    }

    /// `AckermannRateControl::updateRateControl`: the normalised steering for a yaw rate
    /// setpoint at measured rate `w`, the motor command standing for `motor_speed`.
    fn rate_control(&mut self, setpoint: f64, w: f64, motor_speed: f64, dt: f64) -> f64 {
        let p = self.params;
        let measured = if w.abs() > p.yaw_rate_th { w } else { 0.0 };
        let speed = if motor_speed.abs() > p.speed_th {
            motor_speed
        } else {
            0.0
        };
        if speed.abs() <= f64::EPSILON {
            self.rate_integral = 0.0;
            return 0.0;
        }
        let limit = (speed.abs() * p.max_steer.tan() / p.wheel_base).min(p.yaw_rate_limit);
        let constrained = setpoint.clamp(-limit, limit);
        if p.yaw_accel_limit > f64::EPSILON {
            if (self.adjusted_rate - measured).abs() > (constrained - measured).abs() {
                self.adjusted_rate = measured;
            }
            let step = p.yaw_accel_limit * dt;
            self.adjusted_rate += (constrained - self.adjusted_rate).clamp(-step, step);
        } else {
            self.adjusted_rate = constrained;
        }
        let mut steering = (self.adjusted_rate * p.wheel_base / speed).atan() * p.yaw_rate_corr;
        if speed > f64::EPSILON {
            let err = self.adjusted_rate - measured;
            steering += pi(&mut self.rate_integral, p.yaw_rate_p, p.yaw_rate_i, err, dt);
        }
        clamp_unit(steering / p.max_steer)
    }
}

/// `state` moved towards `target` by at most `step`.
fn slew_to(state: f64, target: f64, step: f64) -> f64 {
    if !target.is_finite() {
        return state;
    }
    state + (target - state).clamp(-step, step)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::Unicycle;
    use crate::stock_law::testing::non_finite_target;
    use crate::Disturbance;
    use nalgebra::Vector4;

    fn exact_plant() -> (Unicycle, NominalParams) {
        let nominal = NominalParams {
            mass: 0.2,
            inertia: 6.89e-5,
            ..NominalParams::default()
        };
        let plant = nominal.exact_plant();
        (Unicycle::new(plant), nominal)
    }

    #[test]
    fn the_sih_rover_holds_a_speed_under_friction_and_drag_and_starts_past_static_friction() {
        let rover = SihRover::default();
        let still = State::default();
        // 0.2 throttle (80 N) does not break 98.1 N of static friction; 0.3 does.
        assert_eq!(rover.accelerations(&still, [0.2, 0.0], 1e-3).0, 0.0);
        let (a, _) = rover.accelerations(&still, [0.3, 0.0], 1e-3);
        assert!((a - (120.0 - 98.1) / 20.0).abs() < 1e-9, "{a}");
        // Rolling north at 0.6 m/s: 58.86 N of friction and 18 N of drag.
        let rolling = State {
            v: 0.6,
            ..State::default()
        };
        let thr = (58.86 + 50.0 * 0.36) / 400.0;
        assert!(rover.accelerations(&rolling, [thr, 0.0], 1e-3).0.abs() < 1e-9);
        // Heading north-east the drag per axis is smaller: it speeds up.
        let diagonal = State {
            th: std::f64::consts::FRAC_PI_4,
            ..rolling
        };
        assert!(rover.accelerations(&diagonal, [thr, 0.0], 1e-3).0 > 0.0);
        // Steady turn of the bicycle model: w = v delta / L.
        let delta = 0.2 * rover.max_steer;
        let turning = State {
            w: 0.6 * delta / rover.wheel_base,
            ..rolling
        };
        let (_, yaw_accel) = rover.accelerations(&turning, [thr, 0.2], 1e-3);
        assert!(
            (yaw_accel + rover.kdw * turning.w / rover.izz).abs() < 1e-9,
            "{yaw_accel}"
        );
    }

    /// Runs the law on the exact plant behind a target on a 3 m circle at 0.2 rad/s,
    /// optionally led by `lead(v)` along its velocity, for `t_end` seconds; the mean along-track
    /// and cross-track (positive: to the right, inside the circle) errors and the RMS error
    /// over the last 20 s.
    fn circle(lead: impl Fn(f64) -> f64, t_end: f64) -> (f64, f64, f64) {
        circle_steered_by(lead, 0.0, t_end)
    }

    /// [`circle`] with the law steering by a heading `heading_error` clockwise of the truth.
    fn circle_steered_by(
        lead: impl Fn(f64) -> f64,
        heading_error: f64,
        t_end: f64,
    ) -> (f64, f64, f64) {
        let (u, nominal) = exact_plant();
        let mut law = Px4AckermannLaw::new(nominal);
        law.heading_error = heading_error;
        let (r, w) = (3.0, 0.2);
        let mut x = State::default();
        let dt = 1e-3;
        let (mut along, mut cross, mut sq, mut n) = (0.0, 0.0, 0.0, 0);
        for k in 0..(t_end / dt) as usize {
            let t = k as f64 * dt;
            // The slot starts at the rover heading north, the centre 3 m east.
            let (s, c) = (w * t).sin_cos();
            let p = Vector2::new(r * s, r - r * c);
            let v = Vector2::new(r * w * c, r * w * s);
            let d = lead(v.norm());
            let aim = p + v.normalize() * d;
            let target = Vector4::new(aim.x, aim.y, v.x, v.y);
            let input = law.step(&x, &target, dt);
            x = u.rk4_step(&x, input, &Disturbance::Zero, t, dt);
            assert!(x.is_finite());
            if t > t_end - 20.0 {
                let e = x.position() - p;
                let tangent = v.normalize();
                along += e.dot(&tangent);
                cross += tangent.x * e.y - tangent.y * e.x;
                sq += e.norm_squared();
                n += 1;
            }
        }
        let n = f64::from(n);
        (along / n, cross / n, (sq / n).sqrt())
    }

    #[test]
    fn trails_a_moving_slot_by_its_braking_distance_and_holds_it_when_led() {
        // Position alone: it settles where its braking curve asks for the speed it needs, 0.615
        // m/s for 0.6 m/s on the SIH's open-loop throttle: 0.43 m behind (measured on the SIH
        // rover in Offboard on this circle: 0.40 m behind, 0.41 m RMS).
        let (along, cross, rms) = circle(|_| 0.0, 60.0);
        eprintln!("position alone: along {along:.3} m, cross {cross:.3} m, RMS {rms:.3} m");
        assert!((-0.46..-0.38).contains(&along), "{along}");
        assert!((0.38..0.48).contains(&rms), "{rms}");
        // Led by the braking distance at the slot's speed (station::setpoint::Px4Lead): on the slot
        // within a few centimetres (the SIH rover: 0.055 m RMS).
        let lead = |v: f64| (v * v + 3.6 * v) / 6.0;
        let (along, cross, rms) = circle(lead, 60.0);
        eprintln!("led: along {along:.3} m, cross {cross:.3} m, RMS {rms:.3} m");
        assert!(
            along.abs() < 0.05 && cross.abs() < 0.08 && rms < 0.08,
            "{along} {cross} {rms}"
        );
    }

    #[test]
    fn it_steers_by_its_estimated_heading() {
        // Led onto the slot, a heading estimate 0.13 rad anticlockwise of the truth (PX4's SIH
        // rover, vehicle-sim's PX4_YAW_BIAS) turns the rover that much clockwise of where it
        // aims: it drives inside the circle, by about the lead (0.42 m) times the angle.
        let lead = |v: f64| (v * v + 3.6 * v) / 6.0;
        let (_, cross0, _) = circle(lead, 60.0);
        let (along, cross, rms) = circle_steered_by(lead, -0.13, 60.0);
        eprintln!("steered by -0.13 rad: along {along:.3} m, cross {cross:.3} m, RMS {rms:.3} m");
        let shift = cross - cross0;
        assert!((0.03..0.08).contains(&shift), "{cross0} -> {cross}");
        assert!(rms < 0.12, "{rms}");
    }

    #[test]
    fn limits_are_the_airframes() {
        let (_, nominal) = exact_plant();
        let law = Px4AckermannLaw::new(nominal);
        let p = law.params;
        let x = State::default();
        // Far ahead: the speed limit; behind: the speed reduced by the course error, but not
        // below the speed at which the steering reaches RO_YAW_RATE_LIM (1.75 m/s).
        assert_eq!(
            law.speed_and_yaw(&x, &Vector4::new(100.0, 0.0, 0.0, 0.0)),
            (3.0, 0.0)
        );
        let (speed, _) = law.speed_and_yaw(&x, &Vector4::new(-100.0, 1.0, 0.0, 0.0));
        let min_speed = p.wheel_base * p.yaw_rate_limit / p.max_steer.tan();
        assert!(
            (speed - min_speed).abs() < 1e-9 && (1.74..1.76).contains(&speed),
            "{speed}"
        );
        // Close: the braking curve, 0.6 m/s at 0.42 m.
        let (speed, _) = law.speed_and_yaw(&x, &Vector4::new(0.42, 0.0, 0.0, 0.0));
        assert!((speed - 0.6).abs() < 1e-9, "{speed}");
    }

    #[test]
    fn an_auto_mode_leaves_its_acceptance_radius_behind() {
        let (u, nominal) = exact_plant();
        let mut law = Px4AckermannLaw::new(nominal);
        let x = State::default();
        let near = Vector4::new(0.3, 0.0, 0.0, 0.0);
        assert!(
            law.speed_and_yaw(&x, &near).0 > 0.0,
            "Offboard from boot drives to it"
        );
        // Hold: within NAV_ACC_RAD it stops; back in Offboard the radius stays.
        law.set_auto(true);
        let mut s = x;
        for k in 0..100 {
            let input = law.step(&s, &near, 1e-3);
            s = u.rk4_step(&s, input, &Disturbance::Zero, k as f64 * 1e-3, 1e-3);
        }
        law.set_auto(false);
        assert_eq!(law.acceptance_radius(), 0.5);
        assert_eq!(law.speed_and_yaw(&x, &near).0, 0.0);
        law.reset();
        assert_eq!(law.acceptance_radius(), 0.5, "disarming does not clear it");
    }

    #[test]
    fn the_target_velocity_is_not_used_and_non_finite_targets_give_finite_inputs() {
        let (_, nominal) = exact_plant();
        let x = State {
            x: 0.1,
            y: 0.2,
            th: 0.3,
            v: 0.5,
            w: 0.1,
        };
        let mut a = Px4AckermannLaw::new(nominal);
        let mut b = a;
        for _ in 0..30 {
            let ua = a.step(&x, &Vector4::new(2.0, 1.0, 0.0, 0.0), 1e-3);
            let ub = b.step(&x, &Vector4::new(2.0, 1.0, -3.0, 5.0), 1e-3);
            assert_eq!(ua, ub);
        }
        let mut c = Px4AckermannLaw::new(nominal);
        let u = c.step(&x, &non_finite_target(), 1e-3);
        assert!(u.force.is_finite() && u.torque.is_finite());
    }
}
