//! The vehicle-side runtime core: what the `vehicle-sim` process does between bytes, with the
//! time passed in. It accepts setpoints from the ground station, picks the target the
//! controller tracks at each step (fresh, coasted forward along its velocity, or a hold point),
//! steps the [`Vehicle`] on a fixed internal step, and produces telemetry at its own rate with
//! Omega averaged over each telemetry period (so the ground station's integral of Omega stays
//! exact at that resolution).
//!
//! Arming and the commanded mode ([`FlightMode`]) decide what the controller does: disarmed,
//! the brakes are on and the plant does not move; in HOLD it holds where HOLD began; in
//! FORMATION it tracks, coasts and holds as the setpoints allow. A runtime starts armed in
//! FORMATION (the paper's vehicles); the node disarms it at boot unless told to autostart.

use crate::controller::{Controller, Target};
use crate::stock::StockTarget;
use crate::vehicle::{Vehicle, VehicleConfig};
use nalgebra::{Vector2, Vector4};
use proto::contract::{
    FlightMode, TargetSetpoint, VehicleMode, VehicleStatus, VehicleTelemetry, TELEMETRY_RATE_HZ,
};
use std::collections::VecDeque;

/// Timing parameters of the runtime.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RuntimeConfig {
    /// Internal control and integration step [s] (default 0.001).
    pub step: f64,
    /// Telemetry period [s] (default 0.02, i.e. 50 Hz).
    pub telemetry_period: f64,
    /// A setpoint older than this makes the vehicle coast [s] (default 0.1: five missed
    /// 50 Hz setpoints).
    pub coast_after: f64,
    /// A setpoint older than this makes the vehicle brake and hold [s] (default 1, as PX4's
    /// offboard loss timeout).
    pub hold_after: f64,
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        Self {
            step: 0.001,
            telemetry_period: 1.0 / TELEMETRY_RATE_HZ,
            coast_after: 0.1,
            hold_after: 1.0,
        }
    }
}

/// A setting refused because its value is out of range: nothing changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("value out of range; nothing changed")]
pub struct OutOfRange;

/// Whether a setpoint was taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SetpointOutcome {
    /// It is now the target.
    Accepted,
    /// Its time of validity is older than the newest already used.
    Stale,
}

#[derive(Debug, Clone, Copy)]
struct Active {
    setpoint: TargetSetpoint,
    received: f64,
}

/// One robot with its setpoint handling, stepped in its own time (seconds since start).
#[derive(Debug, Clone)]
pub struct VehicleRuntime {
    cfg: RuntimeConfig,
    vehicle: Vehicle,
    /// Local time of the next step.
    t: f64,
    steps: u64,
    active: Option<Active>,
    hold_point: Vector2<f64>,
    mode: VehicleMode,
    target: Target,
    omega_sum: Vector2<f64>,
    omega_count: u32,
    /// Time, hand position and heading after each of the last steps, one telemetry period
    /// of them: telemetry reports the mean hand velocity and turn rate over that period
    /// ([`VehicleRuntime::peek`]).
    history: VecDeque<(f64, Vector2<f64>, f64)>,
    next_telemetry: f64,
    /// Armed: the controller drives the plant. Disarmed: brakes on, nothing moves.
    armed: bool,
    /// The commanded mode.
    flight_mode: FlightMode,
    /// A stock autopilot's target ([`crate::stock`]) and when it arrived: tracked in place of
    /// the setpoints while there is one.
    stock_target: Option<(StockTarget, f64)>,
    /// Why the vehicle ran away, once it did ([`RUNAWAY_SPEED`]): it then brakes and holds
    /// until it is disarmed or commanded HOLD, whatever it is sent.
    diverged: Option<String>,
    /// The divergence not yet announced.
    unannounced: Option<String>,
}

/// A hand speed no rover of this kind reaches [m/s]: beyond it (or with a state that is not
/// finite, or a turn rate beyond [`RUNAWAY_TURN_RATE`]) the controller has run away, whatever
/// its gains, and the vehicle brakes and holds rather than carry on.
pub const RUNAWAY_SPEED: f64 = 25.0;
/// A turn rate no rover of this kind reaches [rad/s].
pub const RUNAWAY_TURN_RATE: f64 = 100.0;
/// A tracking error no formation asks for [m]: the hand this far from its target has lost it.
pub const RUNAWAY_ERROR: f64 = 1000.0;

impl VehicleRuntime {
    /// A vehicle at its initial state, holding that position until a setpoint arrives.
    pub fn new(vehicle: &VehicleConfig, cfg: RuntimeConfig) -> Self {
        let v = Vehicle::new(vehicle);
        let (z, th) = (v.zeta(), v.state().th);
        Self {
            cfg,
            vehicle: v,
            t: 0.0,
            steps: 0,
            active: None,
            hold_point: Vector2::new(z[0], z[1]),
            mode: VehicleMode::Holding,
            target: Vector4::new(z[0], z[1], 0.0, 0.0),
            omega_sum: Vector2::zeros(),
            omega_count: 0,
            history: VecDeque::from([(0.0, Vector2::new(z[0], z[1]), th)]),
            next_telemetry: 0.0,
            armed: true,
            flight_mode: FlightMode::Formation,
            stock_target: None,
            diverged: None,
            unannounced: None,
        }
    }

    /// Why the vehicle ran away, while it holds for it.
    pub fn diverged(&self) -> Option<&str> {
        self.diverged.as_deref()
    }

    /// The divergence to announce (a STATUSTEXT), once.
    pub fn take_divergence(&mut self) -> Option<String> {
        self.unannounced.take()
    }

    /// After a controlled step: whether the state has run away from anything a rover does.
    fn check_runaway(&mut self) {
        let st = *self.vehicle.state();
        let z = self.vehicle.zeta();
        let speed = z[2].hypot(z[3]);
        let error = (z[0] - self.target[0]).hypot(z[1] - self.target[1]);
        let finite = z.iter().all(|v| v.is_finite()) && st.th.is_finite() && st.w.is_finite();
        let why = if !finite {
            "its state is not finite".to_string()
        } else if speed > RUNAWAY_SPEED {
            format!("speed {speed:.3e} m/s")
        } else if st.w.abs() > RUNAWAY_TURN_RATE {
            format!("turn rate {:.3e} rad/s", st.w)
        } else if error > RUNAWAY_ERROR {
            format!("tracking error {error:.3e} m")
        } else {
            return;
        };
        self.diverged = Some(why.clone());
        self.unannounced = Some(why);
    }

    /// Takes a stock autopilot's target received at local time `now` ([`crate::stock`]): it
    /// applies at once, and replaces the last one.
    pub fn on_stock_target(&mut self, now: f64, target: StockTarget) {
        self.stock_target = Some((target, now));
    }

    /// Forgets the stock target (a mode change): the vehicle holds until the next.
    pub fn clear_stock_target(&mut self) {
        self.stock_target = None;
    }

    /// What its heartbeat reports: commanded mode, arming, and the controller's state.
    pub fn status(&self) -> VehicleStatus {
        VehicleStatus::new(self.flight_mode, self.armed, self.mode)
    }

    /// True when armed.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// Arms (the controller takes over from the next step, holding where the vehicle stands
    /// in HOLD, or following the setpoints in FORMATION) or disarms (brakes on at the next
    /// step). Arming an armed vehicle, or disarming a disarmed one, changes nothing.
    pub fn set_armed(&mut self, armed: bool) {
        if !armed {
            self.diverged = None;
        }
        if armed == self.armed {
            return;
        }
        self.armed = armed;
        if armed {
            // The vehicle stood still since it was disarmed: hold there until told otherwise.
            self.hold_point = self.vehicle.state().position();
            self.mode = VehicleMode::Holding;
        }
    }

    /// Switches the commanded mode; HOLD holds where the vehicle is when it takes effect.
    pub fn set_flight_mode(&mut self, mode: FlightMode) {
        if mode == FlightMode::Hold {
            self.diverged = None;
        }
        self.flight_mode = mode;
    }

    /// The timing in force.
    pub fn config(&self) -> RuntimeConfig {
        self.cfg
    }

    /// Changes when a vehicle in FORMATION coasts and holds for want of setpoints [s]; both
    /// finite, positive and `hold_after >= coast_after`, else nothing changes.
    pub fn set_failsafe_times(
        &mut self,
        coast_after: f64,
        hold_after: f64,
    ) -> Result<(), OutOfRange> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if !(ok(coast_after) && ok(hold_after) && hold_after >= coast_after) {
            return Err(OutOfRange);
        }
        self.cfg.coast_after = coast_after;
        self.cfg.hold_after = hold_after;
        Ok(())
    }

    /// The controller (gains, lambda, nominal parameters).
    pub fn controller(&self) -> &Controller {
        self.vehicle.controller()
    }

    /// The controller, to tune it live: changes take effect at the next step.
    pub fn controller_mut(&mut self) -> &mut Controller {
        self.vehicle.controller_mut()
    }

    /// Local time of the next step [s].
    pub fn time(&self) -> f64 {
        self.t
    }

    /// The current mode.
    pub fn mode(&self) -> VehicleMode {
        self.mode
    }

    /// The robot.
    pub fn vehicle(&self) -> &Vehicle {
        &self.vehicle
    }

    /// The robot, to set its controller up.
    pub fn vehicle_mut(&mut self) -> &mut Vehicle {
        &mut self.vehicle
    }

    /// Takes a setpoint received at local time `now`, unless it is older than the newest one
    /// already used (by time of validity).
    pub fn on_setpoint(&mut self, now: f64, setpoint: TargetSetpoint) -> SetpointOutcome {
        if let Some(a) = &self.active {
            if setpoint.time_of_validity_ms < a.setpoint.time_of_validity_ms {
                return SetpointOutcome::Stale;
            }
        }
        self.active = Some(Active {
            setpoint,
            received: now,
        });
        SetpointOutcome::Accepted
    }

    /// Forgets the newest time of validity used, so that the next setpoint is taken whatever
    /// its time: for a ground station whose clock started again (it restarted).
    pub fn forget_validity(&mut self) {
        if let Some(a) = &mut self.active {
            a.setpoint.time_of_validity_ms = 0;
        }
    }

    /// The target at local time `t` and the mode it implies.
    fn choose_target(&mut self, t: f64) -> (VehicleMode, Target) {
        if let Some((st, at)) = self.stock_target {
            let age = t - at;
            if st.timeout.is_some_and(|limit| age > limit) {
                return (VehicleMode::Holding, self.hold());
            }
            let z = self.vehicle.zeta();
            return match st.target([z[0], z[1]], age) {
                Some(target) => (VehicleMode::Tracking, target),
                None => (VehicleMode::Holding, self.hold()),
            };
        }
        let Some(a) = self.active else {
            return (VehicleMode::Holding, self.hold());
        };
        let age = t - a.received;
        if age > self.cfg.hold_after {
            return (VehicleMode::Holding, self.hold());
        }
        // Between setpoints (and while they are late) the last one is carried forward along
        // its own velocity, so 50 Hz setpoints do not turn into a 50 Hz staircase.
        let sp = a.setpoint;
        let dt = age.max(0.0);
        let p = Vector2::new(
            sp.position[0] + sp.velocity[0] * dt,
            sp.position[1] + sp.velocity[1] * dt,
        );
        let mode = if age > self.cfg.coast_after {
            VehicleMode::Coasting
        } else {
            VehicleMode::Tracking
        };
        (mode, Vector4::new(p.x, p.y, sp.velocity[0], sp.velocity[1]))
    }

    /// Brake and hold: the hold point is where the vehicle was when it started holding.
    fn hold(&mut self) -> Target {
        if self.mode != VehicleMode::Holding {
            self.hold_point = self.vehicle.state().position();
        }
        Vector4::new(self.hold_point.x, self.hold_point.y, 0.0, 0.0)
    }

    /// Runs one internal step from `time()`.
    pub fn step(&mut self) {
        let t = self.t;
        // A stock Rover's signed-speed target drives the law directly (no position target).
        let drive = match (self.flight_mode, self.stock_target) {
            (FlightMode::Formation, Some((st, at)))
                if !st.timeout.is_some_and(|limit| t - at > limit) =>
            {
                st.drive
            }
            _ => None,
        };
        if !self.armed || self.diverged.is_some() {
            // Brakes on: the plant stands where it is, whatever the input or the disturbance.
            let z = self.vehicle.zeta();
            self.hold_point = Vector2::new(z[0], z[1]);
            self.mode = VehicleMode::Holding;
            self.target = Vector4::new(z[0], z[1], 0.0, 0.0);
            self.vehicle.brake();
        } else if let Some((speed, turn)) = drive {
            self.mode = VehicleMode::Tracking;
            let z = self.vehicle.zeta();
            self.hold_point = Vector2::new(z[0], z[1]);
            self.target = z;
            let out = self.vehicle.control_drive(speed, turn, self.cfg.step);
            self.omega_sum += out.omega;
            self.vehicle.advance(t, self.cfg.step);
        } else {
            let (mode, target) = match self.flight_mode {
                FlightMode::Formation => self.choose_target(t),
                FlightMode::Hold => (VehicleMode::Holding, self.hold()),
            };
            self.mode = mode;
            self.target = target;
            let out = self.vehicle.control(&target, self.cfg.step);
            self.omega_sum += out.omega;
            let before = *self.vehicle.state();
            self.vehicle.advance(t, self.cfg.step);
            self.check_runaway();
            if self.diverged.is_some() {
                // The step that ran away does not happen: the motors are cut before it, and
                // the brakes hold the vehicle where it was.
                self.vehicle.restore(before);
                self.vehicle.brake();
                self.mode = VehicleMode::Holding;
                self.hold_point = self.vehicle.state().position();
            }
        }
        self.omega_count += 1;
        self.steps += 1;
        // Time from the step count, so it never accumulates rounding drift.
        self.t = self.steps as f64 * self.cfg.step;
        self.remember();
    }

    /// Keeps the state after this step, and one telemetry period of states before it.
    fn remember(&mut self) {
        let z = self.vehicle.zeta();
        let n = (self.cfg.telemetry_period / self.cfg.step).round().max(1.0) as usize;
        self.history
            .push_back((self.t, Vector2::new(z[0], z[1]), self.vehicle.state().th));
        while self.history.len() > n + 1 {
            self.history.pop_front();
        }
    }

    /// Telemetry, when a telemetry period has elapsed: the state at `time()`, the target
    /// tracked in the last step and Omega averaged over the steps since the previous report.
    pub fn telemetry(&mut self) -> Option<VehicleTelemetry> {
        if self.t + 1e-9 < self.next_telemetry {
            return None;
        }
        self.next_telemetry += self.cfg.telemetry_period;
        Some(self.sample())
    }

    /// Telemetry now, whatever the period: [`VehicleRuntime::peek`], after which Omega's
    /// average starts again (the streams schedule, `crate::streams`, calls it once per
    /// telemetry period).
    pub fn sample(&mut self) -> VehicleTelemetry {
        let t = self.peek();
        self.omega_sum = Vector2::zeros();
        self.omega_count = 0;
        t
    }

    /// The hand velocity and the turn rate, each its mean over the last telemetry period (the
    /// state's own before the first step): what every telemetry message reports, see
    /// [`VehicleRuntime::peek`].
    pub fn mean_rates(&self) -> (Vector2<f64>, f64) {
        let z = self.vehicle.zeta();
        let s = self.vehicle.state();
        match self.history.front() {
            Some(&(t0, p0, th0)) if self.t - t0 > 0.5 * self.cfg.step => {
                let span = self.t - t0;
                ((Vector2::new(z[0], z[1]) - p0) / span, (s.th - th0) / span)
            }
            _ => (Vector2::new(z[2], z[3]), s.w),
        }
    }

    /// The state at `time()`, the target tracked in the last step and Omega averaged over the
    /// steps since the last [`VehicleRuntime::sample`], without starting the average again
    /// (for a telemetry message requested off its schedule).
    ///
    /// The hand velocity and the turn rate are their means over the last telemetry period (the
    /// displacement and the heading's change over that time), not the state's at `time()`: the
    /// explicit super-twisting law chatters at the step's Nyquist rate, the turn rate
    /// alternating between about 0 and twice its mean from one step to the next, with a phase
    /// that every applied setpoint sets. A sample of the state itself every 20 steps sees one
    /// extreme, decided by the parity of the steps the setpoints landed on: in real time chance
    /// (the validity clock's offset from arrivals), on virtual time a constant. The hand
    /// velocity then came turned by about `hand * w / v` one way or the other (0.03 rad on a
    /// 1.5 m circle at 0.3 m/s), and the ground station's prediction with it.
    pub fn peek(&self) -> VehicleTelemetry {
        let z = self.vehicle.zeta();
        let s = self.vehicle.state();
        let (velocity, turn_rate) = self.mean_rates();
        let omega = if self.omega_count > 0 {
            self.omega_sum / self.omega_count as f64
        } else {
            Vector2::zeros()
        };
        let sliding = self.vehicle.last_control().sliding;
        VehicleTelemetry {
            time_boot_ms: (self.t * 1000.0).round() as u32,
            position: [z[0], z[1]],
            velocity: [velocity.x, velocity.y],
            heading: s.th,
            turn_rate,
            target_position: [self.target[0], self.target[1]],
            target_velocity: [self.target[2], self.target[3]],
            omega: [omega.x, omega.y],
            sliding: [sliding.x, sliding.y],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Disturbance, NominalParams, PlantParams, StaGains, State};

    fn vehicle() -> VehicleConfig {
        VehicleConfig {
            follow_gain: 0.1,
            plant: PlantParams::default(),
            nominal: NominalParams::default(),
            lambda: [1.0, 1.0],
            gains: StaGains::default(),
            controller: Default::default(),
            disturbance: Disturbance::paper(1),
            initial: State::from_array([-1.0, 1.0, 0.0, 0.0, 0.3]),
        }
    }

    fn setpoint(ms: u32, p: [f64; 2], v: [f64; 2]) -> TargetSetpoint {
        TargetSetpoint {
            time_of_validity_ms: ms,
            target_system: 2,
            position: p,
            velocity: v,
        }
    }

    fn run_until(rt: &mut VehicleRuntime, t: f64) {
        while rt.time() < t - 1e-9 {
            rt.step();
        }
    }

    #[test]
    fn holds_its_start_until_a_setpoint_arrives() {
        let mut rt = VehicleRuntime::new(&vehicle(), RuntimeConfig::default());
        run_until(&mut rt, 2.0);
        assert_eq!(rt.mode(), VehicleMode::Holding);
        let z = rt.vehicle().zeta();
        assert!(
            (z[0] + 1.0).abs() < 0.01 && (z[1] - 1.0).abs() < 0.01,
            "drifted to {z:?}"
        );
    }

    #[test]
    fn tracks_then_coasts_then_holds_then_resumes() {
        let cfg = RuntimeConfig::default();
        let mut rt = VehicleRuntime::new(&vehicle(), cfg);
        rt.on_setpoint(0.0, setpoint(100, [-1.0, 1.0], [0.1, 0.0]));
        for k in 1..=150 {
            run_until(&mut rt, k as f64 * 0.02);
            let t = rt.time();
            rt.on_setpoint(t, setpoint(100 + 20 * k, [-1.0 + 0.1 * t, 1.0], [0.1, 0.0]));
        }
        assert_eq!(rt.mode(), VehicleMode::Tracking);
        let x_at_loss = rt.vehicle().zeta()[0];
        run_until(&mut rt, 3.0 + 0.5);
        assert_eq!(rt.mode(), VehicleMode::Coasting);
        // Coasting follows the last setpoint's velocity.
        assert!(rt.vehicle().zeta()[0] > x_at_loss + 0.03);
        run_until(&mut rt, 3.0 + 1.05);
        assert_eq!(rt.mode(), VehicleMode::Holding);
        run_until(&mut rt, 6.0);
        let z = rt.vehicle().zeta();
        assert!(z[2].abs() < 0.01 && z[3].abs() < 0.01, "not stopped: {z:?}");
        let t = rt.time();
        assert_eq!(
            rt.on_setpoint(t, setpoint(10_000, [0.0, 1.0], [0.0, 0.0])),
            SetpointOutcome::Accepted
        );
        rt.step();
        assert_eq!(rt.mode(), VehicleMode::Tracking);
    }

    #[test]
    fn older_setpoints_are_refused() {
        let mut rt = VehicleRuntime::new(&vehicle(), RuntimeConfig::default());
        assert_eq!(
            rt.on_setpoint(0.0, setpoint(500, [0.0, 0.0], [0.0, 0.0])),
            SetpointOutcome::Accepted
        );
        assert_eq!(
            rt.on_setpoint(0.1, setpoint(499, [5.0, 5.0], [0.0, 0.0])),
            SetpointOutcome::Stale
        );
        assert_eq!(
            rt.on_setpoint(0.1, setpoint(500, [0.0, 0.0], [0.0, 0.0])),
            SetpointOutcome::Accepted
        );
    }

    #[test]
    fn telemetry_comes_at_its_rate_with_omega_averaged() {
        let mut rt = VehicleRuntime::new(&vehicle(), RuntimeConfig::default());
        rt.on_setpoint(0.0, setpoint(0, [0.0, 0.0], [0.0, 0.0]));
        let mut reports = Vec::new();
        let mut omegas = Vec::new();
        if let Some(t) = rt.telemetry() {
            reports.push(t);
        }
        for _ in 0..1000 {
            rt.step();
            omegas.push(rt.vehicle().last_control().omega);
            if let Some(t) = rt.telemetry() {
                reports.push(t);
            }
        }
        assert_eq!(reports.len(), 51, "one at t = 0 and one every 20 ms");
        assert_eq!(reports[1].time_boot_ms, 20);
        let mean: Vector2<f64> = omegas[..20].iter().sum::<Vector2<f64>>() / 20.0;
        assert!(
            (reports[1].omega[0] - mean.x).abs() < 1e-12
                && (reports[1].omega[1] - mean.y).abs() < 1e-12
        );
    }

    /// The hand point on a circle of radius 1.5 m at 0.3 m/s (turn rate 0.2 rad/s), from the
    /// origin counter-clockwise.
    fn on_circle(t: f64) -> ([f64; 2], [f64; 2]) {
        let (r, v) = (1.5, 0.3);
        let a = v / r * t;
        ([r * a.sin(), r - r * a.cos()], [v * a.cos(), v * a.sin()])
    }

    /// Telemetry reports the mean rates, not one extreme of the explicit law's chattering:
    /// whichever parity of steps the setpoints land on, the same turn rate (0.2 rad/s, where
    /// the state alternates between about 0 and 0.4 from step to step) and the same angle
    /// between the hand velocity and the heading (`atan(hand w / v)`, 0.03 rad, less the
    /// 10 ms of rotation the mean over the period lags).
    #[test]
    fn telemetry_rates_do_not_depend_on_the_parity_of_the_setpoint_steps() {
        use std::f64::consts::PI;
        let report = |phase: u64| {
            let mut rt =
                VehicleRuntime::new(&crate::paper_robot(0).unwrap(), RuntimeConfig::default());
            let (mut w, mut angle, mut n) = (0.0, 0.0, 0.0);
            for k in 0..16_000u64 {
                if k % 20 == phase {
                    let t = rt.time();
                    let (p, v) = on_circle(t);
                    rt.on_setpoint(t, setpoint(k as u32, p, v));
                }
                if let Some(tel) = rt.telemetry() {
                    if k >= 8_000 {
                        let v = tel.velocity;
                        let d = v[1].atan2(v[0]) - tel.heading;
                        angle += (d + PI).rem_euclid(2.0 * PI) - PI;
                        w += tel.turn_rate;
                        n += 1.0;
                    }
                }
                rt.step();
            }
            (w / n, angle / n)
        };
        let (even, odd) = (report(0), report(1));
        let hand = crate::paper_robot(0).unwrap().plant.hand;
        let geometry = (hand * 0.2 / 0.3_f64).atan();
        for (w, angle) in [even, odd] {
            assert!(
                (w - 0.2).abs() < 0.002,
                "turn rate {w}, even {even:?}, odd {odd:?}"
            );
            assert!(
                (angle - geometry).abs() < 0.004,
                "angle {angle} against {geometry}, even {even:?}, odd {odd:?}"
            );
        }
        assert!((even.1 - odd.1).abs() < 0.001, "even {even:?}, odd {odd:?}");
    }
}
