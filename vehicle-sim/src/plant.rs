//! The unicycle (differential-drive) plant with its true parameters, paper eq. (1)-(3).
//!
//! Owns the state `X = [x, y, v, w, th]`, the vector field with the hand-position output, the
//! map `X -> zeta` (eq. 3) and one classical RK4 step. It knows nothing about control: the
//! input `u = [F, tau]` and the disturbance come in as arguments, the time too.

use crate::disturbance::Disturbance;
pub use crate::input::Input;
use nalgebra::{Vector2, Vector4};
use serde::{Deserialize, Serialize};

/// True physical parameters of one robot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantParams {
    /// Mass m [kg] (paper Table I: 0.2), in [1e-3, 1e4].
    pub mass: f64,
    /// Moment of inertia I [kg m^2] (paper Table I: 6.89e-5), in [1e-7, 1e4].
    pub inertia: f64,
    /// Distance l from the wheel axle to the hand point [m] (paper Table I: 0.045), in
    /// [1e-4, 10].
    pub hand: f64,
}

impl Default for PlantParams {
    fn default() -> Self {
        Self {
            mass: 0.2,
            inertia: 6.89e-5,
            hand: 0.045,
        }
    }
}

/// Plant state `X = [x, y, v, w, th]`: hand position [m], linear speed [m/s], angular speed
/// [rad/s], heading [rad] (measured from the x axis toward the y axis).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct State {
    /// Hand position x [m].
    pub x: f64,
    /// Hand position y [m].
    pub y: f64,
    /// Linear speed v [m/s].
    pub v: f64,
    /// Angular speed w [rad/s].
    pub w: f64,
    /// Heading th [rad].
    pub th: f64,
}

impl State {
    /// Builds a state from `[x, y, v, w, th]`.
    pub fn from_array(a: [f64; 5]) -> Self {
        Self {
            x: a[0],
            y: a[1],
            v: a[2],
            w: a[3],
            th: a[4],
        }
    }

    /// The state as `[x, y, v, w, th]`.
    pub fn to_array(self) -> [f64; 5] {
        [self.x, self.y, self.v, self.w, self.th]
    }

    /// Hand position `(x, y)` [m], the output `h(X)` of eq. (1).
    pub fn position(&self) -> Vector2<f64> {
        Vector2::new(self.x, self.y)
    }

    /// Hand velocity `(dx/dt, dy/dt)` [m/s], rows 3-4 of eq. (3).
    pub fn hand_velocity(&self, hand: f64) -> Vector2<f64> {
        let (s, c) = self.th.sin_cos();
        Vector2::new(
            self.v * c - hand * self.w * s,
            self.v * s + hand * self.w * c,
        )
    }

    /// `zeta = [x, y, dx/dt, dy/dt]`, eq. (3).
    pub fn zeta(&self, hand: f64) -> Vector4<f64> {
        let hv = self.hand_velocity(hand);
        Vector4::new(self.x, self.y, hv.x, hv.y)
    }

    fn add_scaled(&self, k: &State, h: f64) -> State {
        State {
            x: self.x + h * k.x,
            y: self.y + h * k.y,
            v: self.v + h * k.v,
            w: self.w + h * k.w,
            th: self.th + h * k.th,
        }
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }
}

/// One robot's dynamics with its true parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Unicycle {
    /// True parameters.
    pub params: PlantParams,
}

impl Unicycle {
    /// A plant with the given true parameters.
    pub fn new(params: PlantParams) -> Self {
        Self { params }
    }

    /// The vector field `dX/dt = f(X) + g(X)(u + d)` of eq. (1)-(2), with the first two rows in
    /// their corrected form (`v cos th - l w sin th`, `v sin th + l w cos th`).
    pub fn derivative(&self, x: &State, u: Input, d: Input) -> State {
        let p = &self.params;
        let (s, c) = x.th.sin_cos();
        State {
            x: x.v * c - p.hand * x.w * s,
            y: x.v * s + p.hand * x.w * c,
            v: (u.force + d.force) / p.mass,
            w: (u.torque + d.torque) / p.inertia,
            th: x.w,
        }
    }

    /// One classical RK4 step of length `dt` from time `t`, with `u` held over the step and the
    /// disturbance evaluated at the stage times `t`, `t + dt/2`, `t + dt/2`, `t + dt`.
    pub fn rk4_step(&self, x: &State, u: Input, dist: &Disturbance, t: f64, dt: f64) -> State {
        self.rk4_step_with(x, u, Self::stage_disturbances(dist, t, dt), dt)
    }

    /// The disturbance at the stage times `t`, `t + dt/2`, `t + dt` of an RK4 step, which
    /// robots sharing one disturbance can compute once ([`Self::rk4_step_with`]).
    pub fn stage_disturbances(dist: &Disturbance, t: f64, dt: f64) -> [Input; 3] {
        let half = 0.5 * dt;
        [dist.at(t), dist.at(t + half), dist.at(t + dt)]
    }

    /// [`Self::rk4_step`] with the disturbance at its stage times given
    /// ([`Self::stage_disturbances`]): the same arithmetic, the same result.
    pub fn rk4_step_with(&self, x: &State, u: Input, d: [Input; 3], dt: f64) -> State {
        let half = 0.5 * dt;
        let [d0, dh, d1] = d;
        let k1 = self.derivative(x, u, d0);
        let k2 = self.derivative(&x.add_scaled(&k1, half), u, dh);
        let k3 = self.derivative(&x.add_scaled(&k2, half), u, dh);
        let k4 = self.derivative(&x.add_scaled(&k3, dt), u, d1);
        let sixth = dt / 6.0;
        State {
            x: x.x + sixth * (k1.x + 2.0 * k2.x + 2.0 * k3.x + k4.x),
            y: x.y + sixth * (k1.y + 2.0 * k2.y + 2.0 * k3.y + k4.y),
            v: x.v + sixth * (k1.v + 2.0 * k2.v + 2.0 * k3.v + k4.v),
            w: x.w + sixth * (k1.w + 2.0 * k2.w + 2.0 * k3.w + k4.w),
            th: x.th + sixth * (k1.th + 2.0 * k2.th + 2.0 * k3.th + k4.th),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plant() -> Unicycle {
        Unicycle::new(PlantParams::default())
    }

    fn run(x0: State, u: Input, dt: f64, t_end: f64) -> State {
        let p = plant();
        let steps = (t_end / dt).round() as usize;
        let mut x = x0;
        for k in 0..steps {
            x = p.rk4_step(&x, u, &Disturbance::Zero, k as f64 * dt, dt);
        }
        x
    }

    #[test]
    fn straight_line_matches_closed_form() {
        // Constant force from rest along heading th0: v = a t, position = a t^2 / 2 along th0.
        let th0: f64 = 0.7;
        let x0 = State {
            x: 0.3,
            y: -0.2,
            th: th0,
            ..State::default()
        };
        let force = 0.05;
        let t = 2.0;
        let x = run(x0, Input { force, torque: 0.0 }, 1e-3, t);
        let a = force / plant().params.mass;
        let dist = 0.5 * a * t * t;
        assert!((x.v - a * t).abs() < 1e-12);
        assert!((x.x - (0.3 + dist * th0.cos())).abs() < 1e-10);
        assert!((x.y - (-0.2 + dist * th0.sin())).abs() < 1e-10);
        assert!(x.w.abs() < 1e-15 && (x.th - th0).abs() < 1e-15);
    }

    #[test]
    fn constant_turn_matches_closed_form() {
        // No input, constant v and w: the axle centre moves on a circle of radius v/w, and the
        // hand point (axle + l * heading) follows it rigidly.
        let (v, w, l) = (0.3, 0.5, plant().params.hand);
        let x0 = State {
            x: l,
            y: 0.0,
            v,
            w,
            th: 0.0,
        };
        let t = 3.0;
        let x = run(x0, Input::default(), 1e-3, t);
        let th = w * t;
        let (cx, cy) = ((v / w) * th.sin(), (v / w) * (1.0 - th.cos()));
        assert!((x.th - th).abs() < 1e-12);
        assert!((x.x - (cx + l * th.cos())).abs() < 1e-9, "x {}", x.x);
        assert!((x.y - (cy + l * th.sin())).abs() < 1e-9, "y {}", x.y);
    }

    #[test]
    fn rk4_error_falls_sixteen_fold_when_step_halves() {
        // Torque-driven turn with a time-varying disturbance: no closed form, so compare against
        // a much finer reference run.
        let x0 = State {
            v: 0.2,
            w: 0.1,
            th: 0.2,
            ..State::default()
        };
        let u = Input {
            force: 0.01,
            torque: 2e-5,
        };
        let dist = Disturbance::paper(1);
        let p = plant();
        let integrate = |dt: f64| {
            let steps = (1.0 / dt).round() as usize;
            let mut x = x0;
            for k in 0..steps {
                x = p.rk4_step(&x, u, &dist, k as f64 * dt, dt);
            }
            x
        };
        let reference = integrate(1e-4);
        let err = |x: State| {
            let (a, b) = (x.to_array(), reference.to_array());
            a.iter()
                .zip(b)
                .map(|(p, q)| (p - q).powi(2))
                .sum::<f64>()
                .sqrt()
        };
        let e1 = err(integrate(0.04));
        let e2 = err(integrate(0.02));
        let ratio = e1 / e2;
        assert!(
            (12.0..20.0).contains(&ratio),
            "error ratio {ratio} (e1 {e1}, e2 {e2})"
        );
    }

    #[test]
    fn zeta_map_agrees_with_plant_derivatives() {
        // d/dt of zeta's position part must equal zeta's velocity part, for any state.
        let p = plant();
        let x = State {
            x: 0.1,
            y: 0.4,
            v: 0.25,
            w: -0.6,
            th: 1.1,
        };
        let deriv = p.derivative(&x, Input::default(), Input::default());
        let z = x.zeta(p.params.hand);
        assert!((deriv.x - z[2]).abs() < 1e-15 && (deriv.y - z[3]).abs() < 1e-15);
        // And numerically along a trajectory: finite difference of zeta[0..2] ~ zeta[2..4].
        let u = Input {
            force: 0.02,
            torque: 1e-5,
        };
        let h = 1e-6;
        let x2 = p.rk4_step(&x, u, &Disturbance::Zero, 0.0, h);
        let z2 = x2.zeta(p.params.hand);
        assert!(((z2[0] - z[0]) / h - z[2]).abs() < 1e-5);
        assert!(((z2[1] - z[1]) / h - z[3]).abs() < 1e-5);
    }
}
