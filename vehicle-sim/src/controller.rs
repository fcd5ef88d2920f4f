//! The vehicle's controller: the sliding variable (eq. 21), the super-twisting algorithm
//! (eq. 23) and the nominal-parameter input map `u = beta_hat^-1 Omega` (eq. 10).
//!
//! The controller knows only nominal parameters (`m_hat`, `I_hat`, exact `l`); the difference
//! to the true plant, the drift term alpha (eq. 8) and the disturbance all end up in the
//! perturbation p (eq. 12) that the super-twisting loop rejects.

use crate::input::Input;
pub use crate::nominal::{NominalParams, Target};
use crate::plant::State;
use nalgebra::{Vector2, Vector4};
use serde::{Deserialize, Serialize};

/// `u = beta_hat(th)^-1 Omega`, eq. (10), with
/// `beta_hat = [[cos th / m_hat, -l sin th / I_hat], [sin th / m_hat, l cos th / I_hat]]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NominalFeedback {
    /// The nominal parameters.
    pub params: NominalParams,
}

impl NominalFeedback {
    /// Maps the auxiliary input Omega [m/s^2] to forces at heading `th`.
    pub fn input(&self, th: f64, omega: Vector2<f64>) -> Input {
        // det(beta_hat) = l / (m_hat I_hat) for every th, so the closed-form inverse is
        // [[m c, m s], [-I s / l, I c / l]].
        let (s, c) = th.sin_cos();
        let p = &self.params;
        Input {
            force: p.mass * (c * omega.x + s * omega.y),
            torque: p.inertia / p.hand * (-s * omega.x + c * omega.y),
        }
    }

    /// The Omega eq. (10) would have mapped to `input` at heading `th` (`beta_hat u`), so
    /// telemetry and the predictors that integrate Omega see the same quantity for every
    /// controller.
    pub fn omega(&self, th: f64, input: Input) -> Vector2<f64> {
        let p = &self.params;
        let (s, c) = th.sin_cos();
        Vector2::new(
            c / p.mass * input.force - p.hand * s / p.inertia * input.torque,
            s / p.mass * input.force + p.hand * c / p.inertia * input.torque,
        )
    }
}

/// `s = lambda * e_p + e_v`, eq. (21), per axis, for the error `e = zeta - target`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlidingVariable {
    /// lambda per axis [1/s] (paper: 1).
    pub lambda: Vector2<f64>,
}

impl SlidingVariable {
    /// The sliding variable for the tracking error `e = zeta - target`.
    pub fn eval(&self, e: &Vector4<f64>) -> Vector2<f64> {
        Vector2::new(self.lambda.x * e[0] + e[2], self.lambda.y * e[1] + e[3])
    }
}

/// Super-twisting gains per axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StaGains {
    /// k1 per axis (paper: 100), each in [1e-3, 1e4].
    #[serde(deserialize_with = "crate::bounds::exact")]
    pub k1: [f64; 2],
    /// k2 per axis (paper: 100), each in [1e-3, 1e4].
    #[serde(deserialize_with = "crate::bounds::exact")]
    pub k2: [f64; 2],
}

impl Default for StaGains {
    fn default() -> Self {
        Self {
            k1: [100.0; 2],
            k2: [100.0; 2],
        }
    }
}

/// How the super-twisting law of eq. (23) is discretised.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default, Serialize, Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerKind {
    /// `sta`: explicit (forward) Euler, the paper's implementation: `Omega_k = -k1
    /// sqrt(|s_k|) sign(s_k) + nu_k`, `nu_{k+1} = nu_k - k2/2 sign(s_k) dt`.
    #[default]
    Sta,
    /// `implicit-sta`: the implicit (backward-Euler) discretization, chattering-free
    /// ([`crate::implicit`]).
    ImplicitSta,
    /// `stock-rover`: not a super-twisting law but what a stock ArduPilot Rover in GUIDED
    /// does with a position and velocity target ([`crate::stock_law`]): target velocity plus
    /// a proportional position correction, turned into a heading and a speed, tracked by the
    /// firmware's turn-rate and speed controllers with its limits.
    StockRover,
    /// `px4-rover`: not a super-twisting law but what a stock PX4 differential rover in
    /// Offboard does with a position setpoint ([`crate::px4_law`]): the position alone, driven
    /// to along the bearing to it at the speed of its braking curve, by the firmware's
    /// velocity, attitude and rate controllers with its limits.
    Px4Rover,
}

proto::named!(ControllerKind, UnknownController, "controller", [
    Sta => "sta",
    ImplicitSta => "implicit-sta",
    StockRover => "stock-rover",
    Px4Rover => "px4-rover",
]);

impl ControllerKind {
    /// True for the stock autopilots' laws (`stock-rover`, `px4-rover`): a follower's law,
    /// not a super-twisting one.
    pub fn is_stock(self) -> bool {
        matches!(self, ControllerKind::StockRover | ControllerKind::Px4Rover)
    }
}

/// The super-twisting algorithm of eq. (23), discretised as `kind` says (default `sta`,
/// forward Euler on nu: `Omega_k = -k1 sqrt(|s_k|) sign(s_k) + nu_k`,
/// `nu_{k+1} = nu_k - k2/2 sign(s_k) dt`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SuperTwisting {
    /// The gains.
    pub gains: StaGains,
    /// The integral state nu.
    pub nu: Vector2<f64>,
    /// The discretization.
    pub kind: ControllerKind,
}

/// `sign(0) = 0`, as SCENARIO.md requires (`f64::signum(0.0)` is 1).
fn sign(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

impl SuperTwisting {
    /// An explicit (`sta`) controller with `nu = 0`.
    pub fn new(gains: StaGains) -> Self {
        Self::with_kind(gains, ControllerKind::Sta)
    }

    /// A controller of `kind` with `nu = 0`.
    pub fn with_kind(gains: StaGains, kind: ControllerKind) -> Self {
        Self {
            gains,
            nu: Vector2::zeros(),
            kind,
        }
    }

    /// Returns Omega for the sliding variable `s`, then advances nu over `dt`.
    pub fn update(&mut self, s: Vector2<f64>, dt: f64) -> Vector2<f64> {
        let mut omega = Vector2::zeros();
        if self.kind == ControllerKind::ImplicitSta {
            for a in 0..2 {
                let g = &self.gains;
                let (o, nu) = crate::implicit::step(s[a], self.nu[a], g.k1[a], 0.5 * g.k2[a], dt);
                omega[a] = o;
                self.nu[a] = nu;
            }
            return omega;
        }
        for a in 0..2 {
            let sg = sign(s[a]);
            omega[a] = -self.gains.k1[a] * s[a].abs().sqrt() * sg + self.nu[a];
            self.nu[a] -= 0.5 * self.gains.k2[a] * sg * dt;
        }
        omega
    }
}

/// One control step's outputs, kept for telemetry and logs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControlOutput {
    /// The tracking error `zeta - target`.
    pub error: Vector4<f64>,
    /// The sliding variable s.
    pub sliding: Vector2<f64>,
    /// The auxiliary input Omega [m/s^2].
    pub omega: Vector2<f64>,
    /// The actuator input u.
    pub input: Input,
}

/// Sliding variable, super-twisting loop and nominal feedback together.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Controller {
    /// eq. (21).
    pub sliding: SlidingVariable,
    /// eq. (23).
    pub sta: SuperTwisting,
    /// eq. (10).
    pub feedback: NominalFeedback,
    /// The stock Rover law, used instead of the three above when `sta.kind` is
    /// [`ControllerKind::StockRover`].
    pub stock: crate::stock_law::StockRoverLaw,
    /// The PX4 rover law, used instead when `sta.kind` is [`ControllerKind::Px4Rover`].
    pub px4: crate::px4_law::Px4RoverLaw,
    /// PX4's Ackermann rover law on the SIH rover, used instead of [`Controller::px4`] when
    /// set: the `px4` profile's vehicle ([`crate::px4_ackermann`] says why it is not a
    /// [`ControllerKind`] of its own).
    pub px4_ackermann: Option<crate::px4_ackermann::Px4AckermannLaw>,
}

impl Controller {
    /// A controller with the given nominal parameters, lambda and gains (explicit `sta`).
    pub fn new(nominal: NominalParams, lambda: [f64; 2], gains: StaGains) -> Self {
        Self::with_kind(nominal, lambda, gains, ControllerKind::Sta)
    }

    /// A controller of `kind` with the given nominal parameters, lambda and gains.
    pub fn with_kind(
        nominal: NominalParams,
        lambda: [f64; 2],
        gains: StaGains,
        kind: ControllerKind,
    ) -> Self {
        Self {
            sliding: SlidingVariable {
                lambda: Vector2::new(lambda[0], lambda[1]),
            },
            sta: SuperTwisting::with_kind(gains, kind),
            feedback: NominalFeedback { params: nominal },
            stock: crate::stock_law::StockRoverLaw::new(nominal),
            px4: crate::px4_law::Px4RoverLaw::new(nominal),
            px4_ackermann: None,
        }
    }

    /// Whether a PX4 vehicle is in an Auto mode (Hold, Return) rather than Offboard
    /// ([`crate::px4_ackermann::Px4AckermannLaw::set_auto`]); nothing for the other laws.
    pub fn set_px4_auto(&mut self, auto: bool) {
        if let Some(law) = &mut self.px4_ackermann {
            law.set_auto(auto);
        }
    }

    /// Clears the integral states (super-twisting nu, the stock laws' integrators and rate
    /// limiters): what disarming does.
    pub fn reset(&mut self) {
        self.sta.nu = Vector2::zeros();
        self.stock.reset();
        self.px4.reset();
        if let Some(law) = &mut self.px4_ackermann {
            law.reset();
        }
    }

    /// One control step of the stock Rover law in one of GUIDED's signed-speed forms
    /// ([`crate::stock_law::StockRoverLaw::step_drive`]): a speed and a turn rate or heading,
    /// no position target. Omega is reported as for the other stock steps; the tracking error
    /// and sliding variable are zero (there is no target to err from).
    pub fn step_drive(
        &mut self,
        x: &State,
        speed: f64,
        turn: crate::stock_law::DriveTurn,
        dt: f64,
    ) -> ControlOutput {
        let input = self.stock.step_drive(x, speed, turn, dt);
        ControlOutput {
            error: Vector4::zeros(),
            sliding: Vector2::zeros(),
            omega: self.feedback.omega(x.th, input),
            input,
        }
    }

    /// One control step: the input for state `x` tracking `target`, integral state advanced by
    /// `dt`.
    pub fn step(&mut self, x: &State, target: &Target, dt: f64) -> ControlOutput {
        let error = x.zeta(self.feedback.params.hand) - target;
        if self.sta.kind.is_stock() {
            let input = if self.sta.kind == ControllerKind::Px4Rover {
                match &mut self.px4_ackermann {
                    Some(law) => law.step(x, target, dt),
                    None => self.px4.step(x, target, dt),
                }
            } else {
                self.stock.step(x, target, dt)
            };
            return ControlOutput {
                error,
                sliding: self.sliding.eval(&error),
                omega: self.feedback.omega(x.th, input),
                input,
            };
        }
        let sliding = self.sliding.eval(&error);
        let omega = self.sta.update(sliding, dt);
        let input = self.feedback.input(x.th, omega);
        ControlOutput {
            error,
            sliding,
            omega,
            input,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{PlantParams, Unicycle};
    use proptest::prelude::*;

    #[test]
    fn nominal_feedback_inverts_beta_hat() {
        let p = NominalParams::default();
        let fb = NominalFeedback { params: p };
        for th in [-2.0, 0.0, 0.4, 3.0] {
            let omega = Vector2::new(0.3, -0.8);
            let u = fb.input(th, omega);
            let (s, c): (f64, f64) = f64::sin_cos(th);
            let back_x = c / p.mass * u.force - p.hand * s / p.inertia * u.torque;
            let back_y = s / p.mass * u.force + p.hand * c / p.inertia * u.torque;
            assert!((back_x - omega.x).abs() < 1e-12 && (back_y - omega.y).abs() < 1e-12);
        }
    }

    #[test]
    fn feedback_with_true_parameters_gives_double_integrator_plus_alpha() {
        // With m_hat = m and I_hat = I, the hand acceleration is Omega + alpha (eq. 11-12).
        let true_p = PlantParams::default();
        let fb = NominalFeedback {
            params: NominalParams {
                mass: true_p.mass,
                inertia: true_p.inertia,
                hand: true_p.hand,
            },
        };
        let plant = Unicycle::new(true_p);
        let x = State {
            x: 0.0,
            y: 0.0,
            v: 0.3,
            w: 0.7,
            th: 0.5,
        };
        let omega = Vector2::new(0.2, -0.1);
        let u = fb.input(x.th, omega);
        let dt = 1e-6;
        let x2 = plant.rk4_step(&x, u, &crate::Disturbance::Zero, 0.0, dt);
        let acc = (x2.hand_velocity(true_p.hand) - x.hand_velocity(true_p.hand)) / dt;
        let (s, c) = x.th.sin_cos();
        let l = true_p.hand;
        let alpha = Vector2::new(
            -x.v * x.w * s - l * x.w * x.w * c,
            x.v * x.w * c - l * x.w * x.w * s,
        );
        assert!((acc - (omega + alpha)).norm() < 1e-4, "acc {acc:?}");
    }

    #[test]
    fn sign_of_zero_is_zero() {
        let mut sta = SuperTwisting::new(StaGains::default());
        let omega = sta.update(Vector2::zeros(), 1e-3);
        assert_eq!(omega, Vector2::zeros());
        assert_eq!(sta.nu, Vector2::zeros());
    }

    #[test]
    fn sta_reaches_and_holds_second_order_sliding_on_perturbed_double_integrator() {
        // s' = a(t) + Omega with |a'| <= delta = 3 < k2 / 2 = 50 (Theorem 1's condition
        // lambda(K2) > 2 delta), a deliberately large bias in a and a far initial s.
        let dt = 1e-4;
        let mut sta = SuperTwisting::new(StaGains::default());
        let mut s = Vector2::new(2.0, -1.5);
        let a = |t: f64| Vector2::new(5.0 + 1.0 * (3.0 * t).sin(), -4.0 + 0.5 * (2.0 * t).cos());
        let mut reached = None;
        let mut worst_after = (0.0_f64, 0.0_f64);
        let steps = (6.0 / dt) as usize;
        for k in 0..steps {
            let t = k as f64 * dt;
            let omega = sta.update(s, dt);
            let ds = a(t) + omega;
            s += ds * dt;
            let small = s.amax() < 1e-3 && ds.amax() < 0.5;
            if reached.is_none() && small {
                reached = Some(t);
            }
            if let Some(t0) = reached {
                if t > t0 + 0.1 {
                    worst_after = (worst_after.0.max(s.amax()), worst_after.1.max(ds.amax()));
                }
            }
        }
        let t0 = reached.expect("sliding neighbourhood never reached");
        assert!(t0 < 3.0, "reached only at {t0}");
        // The discrete STA keeps |s| = O(dt^2) and |ds| = O(dt) once sliding.
        assert!(
            worst_after.0 < 1e-3,
            "s left the neighbourhood: {}",
            worst_after.0
        );
        assert!(
            worst_after.1 < 0.5,
            "ds/dt left the neighbourhood: {}",
            worst_after.1
        );
    }

    /// `s' = a(t) + Omega` from s = (2, -1.5) for 6 s: when sliding was reached and the
    /// largest step-to-step change of Omega after it (t > t0 + 0.5 s).
    fn sliding_run(kind: ControllerKind) -> (f64, f64, f64) {
        let dt = 1e-3;
        let mut sta = SuperTwisting::with_kind(StaGains::default(), kind);
        let mut s = Vector2::new(2.0, -1.5);
        let a = |t: f64| Vector2::new(5.0 + (3.0 * t).sin(), -4.0 + 0.5 * (2.0 * t).cos());
        let (mut reached, mut jump, mut worst_s) = (None, 0.0_f64, 0.0_f64);
        let mut prev: Option<Vector2<f64>> = None;
        for k in 0..6000 {
            let t = k as f64 * dt;
            let omega = sta.update(s, dt);
            s += (a(t) + omega) * dt;
            if reached.is_none() && s.amax() < 1e-2 {
                reached = Some(t);
            }
            if let (Some(t0), Some(p)) = (reached, prev) {
                if t > t0 + 0.5 {
                    jump = jump.max((omega - p).amax());
                    worst_s = worst_s.max(s.amax());
                }
            }
            prev = Some(omega);
        }
        (reached.expect("sliding reached"), jump, worst_s)
    }

    #[test]
    fn implicit_sta_slides_without_chattering() {
        let (t_explicit, jump_explicit, _) = sliding_run(ControllerKind::Sta);
        let (t_implicit, jump_implicit, s_implicit) = sliding_run(ControllerKind::ImplicitSta);
        assert!(
            t_implicit < 3.0 && t_explicit < 3.0,
            "{t_implicit} {t_explicit}"
        );
        // Explicit Euler flips Omega by about k1 sqrt(|s|) + k2 dt / 2 each step; the implicit
        // step follows the perturbation, whose change per step is at most 3e-3.
        assert!(jump_explicit > 0.1, "explicit {jump_explicit}");
        assert!(jump_implicit < 1e-2, "implicit {jump_implicit}");
        // On the sliding set the implicit step cancels s_k without knowing the perturbation,
        // so s_{k+1} = h a(t_k): |s| <= h max|a| = 6e-3 (O(h), not chattering).
        assert!(s_implicit <= 6e-3 + 1e-9, "implicit |s| {s_implicit}");
    }

    #[test]
    fn controller_names_round_trip_and_unknown_ones_are_refused() {
        for k in ControllerKind::ALL {
            assert_eq!(k.name().parse::<ControllerKind>(), Ok(k));
        }
        let e = "twisting"
            .parse::<ControllerKind>()
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("sta, implicit-sta, stock-rover, px4-rover"),
            "{e}"
        );
    }

    proptest! {
        #[test]
        fn controller_output_is_finite_for_finite_input(
            x in -1e3f64..1e3, y in -1e3f64..1e3, v in -1e2f64..1e2, w in -1e2f64..1e2,
            th in -1e3f64..1e3, tx in -1e3f64..1e3, tvy in -1e2f64..1e2,
        ) {
            let mut c = Controller::new(NominalParams::default(), [1.0, 1.0], StaGains::default());
            let state = State { x, y, v, w, th };
            let out = c.step(&state, &Target::new(tx, 0.0, 0.0, tvy), 1e-3);
            prop_assert!(out.omega.iter().all(|v| v.is_finite()));
            prop_assert!(out.input.force.is_finite() && out.input.torque.is_finite());
        }
    }
}
