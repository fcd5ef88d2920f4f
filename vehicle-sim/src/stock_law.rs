//! The follower law of a stock ArduPilot Rover in GUIDED, on our unicycle plant
//! ([`crate::ControllerKind::StockRover`], `stock-rover`).
//!
//! What the firmware does with a position and velocity target, in its own form (sources in
//! docs/control.md, "The stock Rover law"):
//!
//! 1. Follow form (`AP_Follow`, used by `Rover/mode_follow.cpp`): desired velocity = target
//!    velocity + `FOLL_POS_P` x position error.
//! 2. GUIDED turns a velocity into a heading and a speed (`Rover/GCS_Mavlink.cpp`
//!    `handle_set_position_target_local_ned` -> `ModeGuided::set_desired_heading_and_speed`:
//!    heading `atan2(vy, vx)`, speed `|v|`), the speed capped at the mode's speed (`WP_SPEED`).
//! 3. `Mode::calc_steering_to_heading` -> `AR_AttitudeControl::get_steering_out_heading`: turn
//!    rate = `ATC_STR_ANG_P` x heading error, limited to `ATC_STR_RAT_MAX`; then
//!    `get_steering_out_rate`: the rate target's change limited by `ATC_STR_ACC_MAX`, steering
//!    = `ATC_STR_RAT_FF` x rate + PI on the rate error (`ATC_STR_RAT_P`, `_I`, `_IMAX`), in
//!    [-1, 1].
//! 4. `Mode::calc_throttle` -> `AR_AttitudeControl::get_throttle_out_speed`: the desired speed's
//!    change limited by `ATC_ACCEL_MAX`, throttle = `CRUISE_THROTTLE` x speed / `CRUISE_SPEED`
//!    (feed-forward) + PI on the speed error (`ATC_SPEED_P`, `_I`, `_IMAX`), in [-1, 1]; below
//!    `ATC_STOP_SPEED` with a zero desired speed the output is zero.
//!
//! Our plant takes a force and a torque, a real rover's motors take throttle and steering.
//! Between them sits a motor model (ours, the only part that is not the firmware's): each
//! side's motor drives towards the speed its command asks for, as a DC motor with back-EMF
//! does, `F = (m_hat / T) (throttle * V_FULL - v)`, `tau = (I_hat / T) (steering * W_FULL - w)`,
//! with the nominal mass and inertia and `T` = [`MOTOR_TIME_CONSTANT`]. The true mass and
//! inertia differ (the plant's uncertainty) and the disturbance adds to the force and torque,
//! so the firmware's integrators have something to reject. `W_FULL = 1 / ATC_STR_RAT_FF`, so
//! the feed-forward alone gives the turn rate asked for (how ArduPilot's tuning guide sets the
//! FF), and `V_FULL = CRUISE_SPEED / CRUISE_THROTTLE`, so the throttle feed-forward alone gives
//! the speed asked for.
//!
//! Simplified: the controllers' input filters (`_FILT`, 10 Hz) and slew limiters are left out;
//! the law runs at every control step (1 kHz) where the firmware runs at its loop rate
//! (400 Hz by default); no pivot turns, no speed nudge. Backwards only in GUIDED's signed-speed
//! forms ([`StockRoverLaw::step_drive`]): the follow form drives forward.

use crate::input::Input;
use crate::nominal::{NominalParams, Target};
use crate::plant::State;
use nalgebra::Vector2;

/// The firmware's parameters, at ArduPilot Rover's defaults except where our vehicle's scale
/// (a 0.2 kg robot driving at 0.2 m/s) needs other numbers (marked).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StockRoverParams {
    /// `FOLL_POS_P` [1/s]: position error gain of the follow form (`AP_Follow`
    /// `AP_FOLLOW_POS_P_DEFAULT` 0.1).
    pub pos_p: f64,
    /// `WP_SPEED` [m/s], the most GUIDED drives at: 0.5 (ours; the firmware's 2 m/s is ten
    /// times the paper leader's speed).
    pub speed_max: f64,
    /// `CRUISE_SPEED` [m/s]: 0.5 (ours, = `WP_SPEED`).
    pub cruise_speed: f64,
    /// `CRUISE_THROTTLE` [fraction]: 0.5 (the firmware's 50 %).
    pub cruise_throttle: f64,
    /// `ATC_ACCEL_MAX` [m/s^2]: 1.0 (default; also the deceleration, `ATC_DECEL_MAX` = 0).
    pub accel_max: f64,
    /// `ATC_SPEED_P` [throttle per m/s]: 0.2 (default).
    pub speed_p: f64,
    /// `ATC_SPEED_I` [throttle per m]: 0.2 (default).
    pub speed_i: f64,
    /// `ATC_SPEED_IMAX` [throttle]: 1.0 (default).
    pub speed_imax: f64,
    /// `ATC_STOP_SPEED` [m/s]: 0.1 (default).
    pub stop_speed: f64,
    /// `ATC_STR_ANG_P` [1/s]: heading error to turn rate, 2.0 (default).
    pub steer_ang_p: f64,
    /// `ATC_STR_RAT_MAX` [rad/s]: 120 deg/s (default).
    pub rate_max: f64,
    /// `ATC_STR_ACC_MAX` [rad/s^2]: 120 deg/s^2 (default).
    pub rate_accel_max: f64,
    /// `ATC_STR_RAT_FF` [steering per rad/s]: 0.2 (default).
    pub rate_ff: f64,
    /// `ATC_STR_RAT_P` [steering per rad/s]: 0.2 (default).
    pub rate_p: f64,
    /// `ATC_STR_RAT_I` [steering per rad]: 0.2 (default).
    pub rate_i: f64,
    /// `ATC_STR_RAT_IMAX` [steering]: 1.0 (default).
    pub rate_imax: f64,
    /// The motor model's speed time constant [s] (ours, not a parameter of the firmware's):
    /// [`MOTOR_TIME_CONSTANT`].
    pub speed_lag: f64,
    /// The motor model's turn-rate time constant [s] (ours): [`MOTOR_TIME_CONSTANT`].
    pub rate_lag: f64,
    /// The speed the firmware's estimator gives its speed loop, over the true speed: 1 (the
    /// truth), or the SITL's [`SITL_SPEED_ESTIMATE`].
    pub speed_estimate: f64,
    /// What its speed loop holds that estimate at, over the speed asked for: 1, or the
    /// SITL's [`SITL_SPEED_HELD`].
    pub speed_held: f64,
}

/// ArduPilot Rover's SITL (`rover-skid`) reports its speed short of how fast its own
/// reported positions move: GLOBAL_POSITION_INT's velocity is 0.991 of the positions'
/// central difference over 1 s (7-10 mm/s short at 1 m/s on the 10 m circle of
/// `configs/rover-circle.toml`, in every quarter of the circle, on two rovers alike). Its
/// speed loop runs on that estimate, and what the station sees of its velocity is it too.
pub const SITL_SPEED_ESTIMATE: f64 = 0.991;

/// ... and holds that estimate 6.5 mm/s short of the speed GUIDED is asked for at 1 m/s
/// (two rovers, the mean over 25 s of following), so that it truly drives 2.8-3.5 mm/s
/// faster than asked (from its positions: 0.9935 / 0.991 = 1.0025).
pub const SITL_SPEED_HELD: f64 = 0.9935;

impl Default for StockRoverParams {
    fn default() -> Self {
        Self {
            pos_p: 0.1,
            speed_max: 0.5,
            cruise_speed: 0.5,
            cruise_throttle: 0.5,
            accel_max: 1.0,
            speed_p: 0.2,
            speed_i: 0.2,
            speed_imax: 1.0,
            stop_speed: 0.1,
            steer_ang_p: 2.0,
            rate_max: 120f64.to_radians(),
            rate_accel_max: 120f64.to_radians(),
            rate_ff: 0.2,
            rate_p: 0.2,
            rate_i: 0.2,
            rate_imax: 1.0,
            speed_lag: MOTOR_TIME_CONSTANT,
            rate_lag: MOTOR_TIME_CONSTANT,
            speed_estimate: 1.0,
            speed_held: 1.0,
        }
    }
}

impl StockRoverParams {
    /// ArduPilot Rover's SITL skid-steered rover as its own launcher sets it up
    /// (`Tools/autotest/default_params/rover.parm` then `rover-skid.parm`), what
    /// `vehicle-sim --autopilot ardupilot-rover` imitates: `CRUISE_SPEED` 3 m/s at
    /// `CRUISE_THROTTLE` 75 %, `WP_SPEED` 3 m/s, `ATC_SPEED_P` 0.1, `ATC_STR_RAT_FF` 0.75, the
    /// rest at the firmware's defaults. The motor model is the SITL's own rover physics
    /// (`libraries/SITL/SIM_Rover.cpp`, skid steering): the speed approaches throttle x 4 m/s
    /// at 14 m/s^2 per 4 m/s of shortfall (a 0.29 s time constant), the turn rate follows the
    /// motors at once (here within 20 ms).
    pub fn sitl_skid() -> Self {
        Self {
            speed_max: 3.0,
            cruise_speed: 3.0,
            cruise_throttle: 0.75,
            speed_p: 0.1,
            rate_ff: 0.75,
            speed_lag: 4.0 / 14.0,
            rate_lag: 0.02,
            speed_estimate: SITL_SPEED_ESTIMATE,
            speed_held: SITL_SPEED_HELD,
            ..Self::default()
        }
    }
}

/// The motor model's time constant on the nominal plant [s] (ours): 50 ms.
pub const MOTOR_TIME_CONSTANT: f64 = 0.05;

/// The motor model both stock laws drive our plant through (ours, not a firmware's): force
/// and torque driving the forward speed towards `v_cmd` and the turn rate towards `w_cmd`, as
/// DC motors with back-EMF do, with the nominal mass and inertia; zero where not finite.
pub(crate) fn motor_input(nominal: &NominalParams, v_cmd: f64, w_cmd: f64, x: &State) -> Input {
    motor_lag_input(
        nominal,
        v_cmd,
        w_cmd,
        (MOTOR_TIME_CONSTANT, MOTOR_TIME_CONSTANT),
        x,
    )
}

/// [`motor_input`] with time constants of its own for the speed and the turn rate [s].
pub(crate) fn motor_lag_input(
    nominal: &NominalParams,
    v_cmd: f64,
    w_cmd: f64,
    (speed_lag, rate_lag): (f64, f64),
    x: &State,
) -> Input {
    let force = nominal.mass / speed_lag * (v_cmd - x.v);
    let torque = nominal.inertia / rate_lag * (w_cmd - x.w);
    Input {
        force: if force.is_finite() { force } else { 0.0 },
        torque: if torque.is_finite() { torque } else { 0.0 },
    }
}

/// Below this desired speed [m/s] the heading of the velocity is undefined: the last one is
/// kept.
const HEADING_SPEED_MIN: f64 = 1e-6;

/// One step's firmware outputs, for tests and logs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StockOutput {
    /// Desired heading [rad].
    pub heading: f64,
    /// Desired speed after the speed cap [m/s].
    pub speed: f64,
    /// Throttle in [-1, 1].
    pub throttle: f64,
    /// Steering in [-1, 1].
    pub steering: f64,
}

/// The stock Rover law with its integrators and rate limiters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StockRoverLaw {
    /// The firmware's parameters.
    pub params: StockRoverParams,
    /// What the motor model assumes of the plant (mass, inertia).
    pub nominal: NominalParams,
    speed_target: f64,
    speed_integral: f64,
    rate_target: f64,
    rate_integral: f64,
    heading: Option<f64>,
    /// The last step's outputs.
    pub last: StockOutput,
    /// The fence's limits at this step ([`crate::stock_fence`]): the desired speed is cut by
    /// them along the heading, as `Mode::calc_throttle` does through `AC_Avoid::adjust_speed`
    /// at half of `ATC_ACCEL_MAX` (`ATC_DECEL_MAX` 0: the same).
    pub avoid: Option<crate::stock_fence::AvoidLimits>,
}

pub(crate) use proto::rover::wrap_pi;

/// `f(x)` for a finite `x`, else 0.
fn if_finite(x: f64, f: impl FnOnce(f64) -> f64) -> f64 {
    if x.is_finite() {
        f(x)
    } else {
        0.0
    }
}

/// `x` clamped to [-1, 1], 0 where not finite: what the controllers' outputs are cut to.
pub(crate) fn clamp_unit(x: f64) -> f64 {
    if_finite(x, |x| x.clamp(-1.0, 1.0))
}

impl StockRoverLaw {
    /// The law at the firmware's defaults ([`StockRoverParams::default`]) for a plant of these
    /// nominal parameters.
    pub fn new(nominal: NominalParams) -> Self {
        Self {
            params: StockRoverParams::default(),
            nominal,
            speed_target: 0.0,
            speed_integral: 0.0,
            rate_target: 0.0,
            rate_integral: 0.0,
            heading: None,
            last: StockOutput::default(),
            avoid: None,
        }
    }

    /// Clears the integrators and rate limiters (disarmed).
    pub fn reset(&mut self) {
        *self = Self {
            params: self.params,
            ..Self::new(self.nominal)
        };
    }

    /// The desired heading and speed for `target` (`[p*, v*]`) from state `x`: the follow
    /// form and GUIDED's velocity-to-heading-and-speed.
    pub fn heading_and_speed(&mut self, x: &State, target: &Target) -> (f64, f64) {
        let p = &self.params;
        let v = Vector2::new(target[2], target[3])
            + p.pos_p * (Vector2::new(target[0], target[1]) - x.position());
        let speed = v.norm();
        let heading = if speed > HEADING_SPEED_MIN && speed.is_finite() {
            v.y.atan2(v.x)
        } else {
            self.heading.unwrap_or(x.th)
        };
        self.heading = Some(heading);
        let speed = if_finite(speed, |s| s.min(p.speed_max));
        (heading, speed)
    }

    /// One control step of length `dt`: the force and torque for `target` from state `x`.
    pub fn step(&mut self, x: &State, target: &Target, dt: f64) -> Input {
        let (heading, speed) = self.heading_and_speed(x, target);
        let throttle = self.throttle(speed, x, dt);
        let steering = self.steering(heading, x, dt);
        self.output(heading, speed, throttle, steering, x)
    }

    /// One control step of GUIDED's *turn rate and speed* form (`ModeGuided`'s
    /// `TurnRateAndSpeed`: `get_steering_out_rate` for the turn rate, `calc_throttle` for the
    /// signed speed, capped at `WP_SPEED` and `ATC_STR_RAT_MAX`), or of its *heading and
    /// speed* form with a signed speed (`heading` Some: the steering to that heading).
    pub fn step_drive(&mut self, x: &State, speed: f64, turn: DriveTurn, dt: f64) -> Input {
        let p = self.params;
        let speed = if_finite(speed, |s| s.clamp(-p.speed_max, p.speed_max));
        let throttle = self.throttle(speed, x, dt);
        let (heading, steering) = match turn {
            DriveTurn::Rate(rate) => {
                let rate = if_finite(rate, |r| r.clamp(-p.rate_max, p.rate_max));
                (x.th, self.steering_rate(rate, x, dt))
            }
            DriveTurn::Heading(h) => {
                let h = if h.is_finite() { h } else { x.th };
                (h, self.steering(h, x, dt))
            }
        };
        self.output(heading, speed, throttle, steering, x)
    }

    /// Records a step's outputs and drives the motors with its throttle and steering.
    fn output(
        &mut self,
        heading: f64,
        speed: f64,
        throttle: f64,
        steering: f64,
        x: &State,
    ) -> Input {
        self.last = StockOutput {
            heading,
            speed,
            throttle,
            steering,
        };
        self.motors(throttle, steering, x)
    }

    /// `calc_throttle` and `get_throttle_out_speed`: the throttle for a desired speed, for the
    /// rover in state `x` (its forward speed the truth; the loop sees it as its estimator
    /// gives it, and holds it where the firmware does). The acceleration-limited speed is cut
    /// by the fence ([`StockRoverLaw::avoid`]) along the heading the rover faces.
    fn throttle(&mut self, desired: f64, x: &State, dt: f64) -> f64 {
        let p = self.params;
        let (desired, v) = (desired * p.speed_held, x.v * p.speed_estimate);
        let step = p.accel_max * dt;
        self.speed_target += (desired - self.speed_target).clamp(-step, step);
        if let Some(limits) = &self.avoid {
            self.speed_target = limits.adjust_speed(x.th, self.speed_target, 0.5 * p.accel_max);
        }
        if self.speed_target == 0.0 && v.abs() < p.stop_speed {
            self.speed_integral = 0.0;
            return 0.0;
        }
        let err = self.speed_target - v;
        if err.is_finite() {
            self.speed_integral =
                (self.speed_integral + p.speed_i * err * dt).clamp(-p.speed_imax, p.speed_imax);
        }
        let base = self.speed_target / p.cruise_speed * p.cruise_throttle;
        let out = base + p.speed_p * err + self.speed_integral;
        clamp_unit(out)
    }

    /// `get_steering_out_heading` then `get_steering_out_rate`: the steering for a heading.
    fn steering(&mut self, heading: f64, x: &State, dt: f64) -> f64 {
        let p = self.params;
        let desired_rate = (p.steer_ang_p * wrap_pi(heading - x.th)).clamp(-p.rate_max, p.rate_max);
        self.steering_rate(desired_rate, x, dt)
    }

    /// `get_steering_out_rate`: the steering for a turn rate, its change limited by
    /// `ATC_STR_ACC_MAX`, feed-forward plus PI on the rate error.
    fn steering_rate(&mut self, desired_rate: f64, x: &State, dt: f64) -> f64 {
        let p = self.params;
        let step = p.rate_accel_max * dt;
        self.rate_target += (desired_rate - self.rate_target).clamp(-step, step);
        let err = self.rate_target - x.w;
        if err.is_finite() {
            self.rate_integral =
                (self.rate_integral + p.rate_i * err * dt).clamp(-p.rate_imax, p.rate_imax);
        }
        let out = p.rate_ff * self.rate_target + p.rate_p * err + self.rate_integral;
        clamp_unit(out)
    }

    /// The motor model: force and torque driving speed and turn rate towards what throttle
    /// and steering ask for.
    fn motors(&self, throttle: f64, steering: f64, x: &State) -> Input {
        let p = self.params;
        let v_full = p.cruise_speed / p.cruise_throttle;
        let w_full = 1.0 / p.rate_ff;
        motor_lag_input(
            &self.nominal,
            throttle * v_full,
            steering * w_full,
            (p.speed_lag, p.rate_lag),
            x,
        )
    }
}

/// How GUIDED's signed-speed forms turn ([`StockRoverLaw::step_drive`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DriveTurn {
    /// A turn rate [rad/s].
    Rate(f64),
    /// A heading to face [rad].
    Heading(f64),
}

/// What the tests of the follower laws share.
#[cfg(test)]
pub(crate) mod testing {
    use super::*;
    use crate::plant::{PlantParams, Unicycle};
    use crate::Disturbance;
    use nalgebra::Vector4;

    /// Runs a law's `step` on `plant` against a target on the paper leader's circle (R 1 m,
    /// 0.2 rad/s) for `t_end` seconds; returns the mean and the largest position error over
    /// the last 10 s.
    pub(crate) fn circle_run(
        plant: PlantParams,
        dist: &Disturbance,
        t_end: f64,
        mut step: impl FnMut(&State, &Target, f64) -> Input,
    ) -> (f64, f64) {
        let u = Unicycle::new(plant);
        let mut x = State {
            x: 1.0,
            y: -0.2,
            th: 1.2,
            ..State::default()
        };
        let dt = 1e-3;
        let (mut worst, mut sum, mut n) = (0.0_f64, 0.0, 0);
        let steps = (t_end / dt) as usize;
        for k in 0..steps {
            let t = k as f64 * dt;
            let (s, c) = (0.2 * t).sin_cos();
            let target = Vector4::new(c, s, -0.2 * s, 0.2 * c);
            let input = step(&x, &target, dt);
            x = u.rk4_step(&x, input, dist, t, dt);
            if t > t_end - 10.0 {
                let e = (x.position() - Vector2::new(c, s)).norm();
                worst = worst.max(e);
                sum += e;
                n += 1;
            }
        }
        (sum / n as f64, worst)
    }

    /// A target of NaN position and infinite velocity.
    pub(crate) fn non_finite_target() -> Target {
        Vector4::new(f64::NAN, 0.0, f64::INFINITY, 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::testing::non_finite_target;
    use super::*;
    use crate::plant::{PlantParams, Unicycle};
    use crate::Disturbance;
    use nalgebra::Vector4;

    /// [`testing::circle_run`] with this law at follow gain `pos_p`: the largest error.
    fn circle_run(plant: PlantParams, dist: &Disturbance, pos_p: f64, t_end: f64) -> f64 {
        let mut law = StockRoverLaw::new(NominalParams::default());
        law.params.pos_p = pos_p;
        testing::circle_run(plant, dist, t_end, |x, target, dt| law.step(x, target, dt)).1
    }

    #[test]
    fn tracks_a_moving_target_on_the_nominal_plant() {
        let nominal = NominalParams::default();
        let plant = nominal.exact_plant();
        // With the firmware's FOLL_POS_P (0.1/s) the start's error decays with a 10 s time
        // constant; what remains after 60 s (about 5 cm) is the steady error of the follow
        // form: the loops' lag and the hand point's sideways motion in a turn (l w = 9 mm/s)
        // are made up only by a position error of velocity / FOLL_POS_P.
        let e = circle_run(plant, &Disturbance::Zero, 0.1, 60.0);
        assert!(e < 0.08, "error {e}");
        // A stiffer follow gain tracks closer: the law is not just sitting still.
        let e_stiff = circle_run(plant, &Disturbance::Zero, 1.0, 60.0);
        assert!(e_stiff < e && e_stiff < 0.02, "stiff {e_stiff} vs {e}");
    }

    #[test]
    fn holds_the_circle_on_the_true_plant_with_the_paper_disturbance() {
        let e = circle_run(PlantParams::default(), &Disturbance::paper(1), 0.1, 60.0);
        assert!(e < 0.09, "error {e}");
        // Without any position correction the velocity alone cannot undo the start's offset.
        let e_open = circle_run(PlantParams::default(), &Disturbance::paper(1), 0.0, 60.0);
        assert!(e_open > 0.15, "open loop {e_open}");
    }

    #[test]
    fn the_sitl_rover_runs_its_speed_loop_on_its_estimate_as_the_firmware_does() {
        // Straight ahead at 1 m/s on the nominal plant: the exact rover drives at the speed
        // asked for; the SITL's drives 0.9935 / 0.991 of it, and its estimate (what it
        // reports) is 0.9935 of it.
        let speed_after = |params: StockRoverParams| {
            let nominal = NominalParams::default();
            let u = Unicycle::new(nominal.exact_plant());
            let mut law = StockRoverLaw::new(nominal);
            law.params = params;
            let mut x = State::default();
            let dt = 1e-3;
            for k in 0..30_000 {
                let input = law.step_drive(&x, 1.0, DriveTurn::Rate(0.0), dt);
                x = u.rk4_step(&x, input, &Disturbance::Zero, k as f64 * dt, dt);
            }
            x.v
        };
        let exact = StockRoverParams {
            speed_estimate: 1.0,
            speed_held: 1.0,
            ..StockRoverParams::sitl_skid()
        };
        assert!((speed_after(exact) - 1.0).abs() < 1e-4);
        let v = speed_after(StockRoverParams::sitl_skid());
        assert!(
            (v - SITL_SPEED_HELD / SITL_SPEED_ESTIMATE).abs() < 1e-4,
            "{v}"
        );
        assert!((v * SITL_SPEED_ESTIMATE - 0.9935).abs() < 1e-4, "{v}");
    }

    #[test]
    fn limits_are_the_firmwares() {
        let mut law = StockRoverLaw::new(NominalParams::default());
        let x = State::default();
        // A target far away and fast: the speed is capped at WP_SPEED, the speed target
        // ramps at ATC_ACCEL_MAX, the turn-rate target at ATC_STR_ACC_MAX.
        let target = Vector4::new(0.0, 100.0, 0.0, 10.0);
        let dt = 1e-3;
        let (_, speed) = law.heading_and_speed(&x, &target);
        assert_eq!(speed, law.params.speed_max);
        law.step(&x, &target, dt);
        assert!((law.speed_target - law.params.accel_max * dt).abs() < 1e-12);
        assert!((law.rate_target - law.params.rate_accel_max * dt).abs() < 1e-12);
        for _ in 0..5000 {
            law.step(&x, &target, dt);
        }
        assert!((law.rate_target - law.params.rate_max).abs() < 1e-9);
        assert!(law.last.throttle.abs() <= 1.0 && law.last.steering.abs() <= 1.0);
        law.reset();
        assert_eq!(law.speed_target, 0.0);
        assert_eq!(law.rate_integral, 0.0);
    }

    #[test]
    fn non_finite_targets_give_finite_inputs() {
        let mut law = StockRoverLaw::new(NominalParams::default());
        let u = law.step(&State::default(), &non_finite_target(), 1e-3);
        assert!(u.force.is_finite() && u.torque.is_finite());
    }
}
