//! Predictors of the leader's state over the link delay r, as the ground station runs them:
//! `none`, `kinematic`, `standard` (eq. 17), `robust` (eq. 19) and `robust-kinematic`.
//!
//! The leader is seen through `zeta' = A zeta + B (Omega + p)` (eq. 11, 14) with A the double
//! integrator (eq. 7), so `e^{As} = [[I, sI], [0, I]]` and `e^{As} B = [[sI], [I]]`. The input
//! Omega is known to the ground station as samples held over each step; the integral of eq. (17)
//! over the window `[t_k - r, t_k)` is then exact and is kept as two sliding sums, so an update
//! costs the same whatever the horizon N = r / dt.

use crate::ring::Ring;
use nalgebra::{Vector2, Vector4};
use serde::{Deserialize, Serialize};

/// Which prediction the ground station sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PredictorKind {
    /// `zeta_o(t_k)`: the current state, no compensation.
    None,
    /// `e^{Ar} zeta_o(t_k)`: constant-velocity extrapolation.
    Kinematic,
    /// eq. (17): extrapolation plus the exact integral of the known input over the window.
    Standard,
    /// eq. (19): the standard prediction corrected by the disturbance estimate of eq. (18).
    Robust,
    /// eq. (19)'s correction on top of the kinematic extrapolation.
    RobustKinematic,
}

proto::named!(PredictorKind, UnknownPredictor, "predictor", [
    None => "none",
    Kinematic => "kinematic",
    Standard => "standard",
    Robust => "robust",
    RobustKinematic => "robust-kinematic",
]);

/// `e^{As} zeta`: move the position along the velocity for `s` seconds.
pub(crate) fn extrapolate(zeta: &Vector4<f64>, s: f64) -> Vector4<f64> {
    Vector4::new(
        zeta[0] + s * zeta[2],
        zeta[1] + s * zeta[3],
        zeta[2],
        zeta[3],
    )
}

/// A predictor of the leader's state r = N dt ahead, updated once per step.
#[derive(Debug, Clone)]
pub struct Predictor {
    kind: PredictorKind,
    dt: f64,
    horizon: f64,
    /// Omega_j for j = k-N .. k-1, the held inputs inside the window.
    inputs: Ring<Vector2<f64>>,
    /// `sum Omega_j` over the window.
    sum0: Vector2<f64>,
    /// `sum (k - j) Omega_j` over the window.
    sum1: Vector2<f64>,
    /// The uncorrected predictions of the last N steps, for eq. (19).
    history: Ring<Vector4<f64>>,
    steps: usize,
}

impl Predictor {
    /// A predictor with horizon `steps * dt`, for a leader that was at rest at `zeta0` with
    /// `Omega = 0` before the first update.
    pub fn new(kind: PredictorKind, dt: f64, steps: usize, zeta0: Vector4<f64>) -> Self {
        let horizon = steps as f64 * dt;
        Self {
            kind,
            dt,
            horizon,
            inputs: Ring::filled(steps, Vector2::zeros()),
            sum0: Vector2::zeros(),
            sum1: Vector2::zeros(),
            // At rest with zero input, every earlier uncorrected prediction was e^{Ar} zeta0.
            history: Ring::filled(steps, extrapolate(&zeta0, horizon)),
            steps,
        }
    }

    /// Starts again as [`Predictor::new`] would, for a leader at rest at `zeta0`.
    pub fn restart(&mut self, zeta0: Vector4<f64>) {
        *self = Self::new(self.kind, self.dt, self.steps, zeta0);
    }

    /// Which predictor this is.
    pub fn kind(&self) -> PredictorKind {
        self.kind
    }

    /// The horizon r [s].
    pub fn horizon(&self) -> f64 {
        self.horizon
    }

    /// Advances to step k with `zeta = zeta_o(t_k)` and `omega_prev`, the input that was held
    /// over `[t_{k-1}, t_k)`, and returns the prediction of `zeta_o(t_k + r)`.
    pub fn update(&mut self, zeta: Vector4<f64>, omega_prev: Vector2<f64>) -> Vector4<f64> {
        self.slide(omega_prev);
        let base = match self.kind {
            PredictorKind::None => return zeta,
            PredictorKind::Kinematic | PredictorKind::RobustKinematic => {
                extrapolate(&zeta, self.horizon)
            }
            PredictorKind::Standard | PredictorKind::Robust => self.standard(&zeta),
        };
        match self.kind {
            PredictorKind::Robust | PredictorKind::RobustKinematic => {
                // eq. (18)-(19): zeta_o(t_k) - X_o(t_k - r) is what the unknown perturbation did
                // over the last window; assume it does the same over the next one.
                let past = self.history.shift(base);
                base + (zeta - past)
            }
            _ => base,
        }
    }

    /// eq. (17): `e^{Ar} zeta + sum_j integral over [t_j, t_j + dt) of e^{A(t_k - s)} B Omega_j`.
    /// Position part: `Omega_j dt^2 (k - j - 1/2)`; velocity part: `Omega_j dt`.
    fn standard(&self, zeta: &Vector4<f64>) -> Vector4<f64> {
        let dt2 = self.dt * self.dt;
        let dp = (self.sum1 - 0.5 * self.sum0) * dt2;
        let dv = self.sum0 * self.dt;
        let e = extrapolate(zeta, self.horizon);
        Vector4::new(e[0] + dp.x, e[1] + dp.y, e[2] + dv.x, e[3] + dv.y)
    }

    /// Moves the window one step on: `omega_prev` enters with weight 1, the oldest leaves with
    /// weight N, every other weight grows by one.
    fn slide(&mut self, omega_prev: Vector2<f64>) {
        if self.steps == 0 {
            return;
        }
        let oldest = self.inputs.shift(omega_prev);
        self.sum1 -= oldest * self.steps as f64;
        self.sum0 += omega_prev - oldest;
        self.sum1 += self.sum0;
    }

    /// The standard prediction recomputed by direct quadrature of the window (O(N)); used to
    /// check the sliding sums.
    pub fn standard_by_quadrature(&self, zeta: &Vector4<f64>) -> Vector4<f64> {
        let n = self.steps;
        let mut acc = extrapolate(zeta, self.horizon);
        // inputs.buf[head] is the oldest (j = k - N), going forward in time.
        for m in 0..n {
            let omega = self.inputs.oldest_first(m);
            let age = (n - m) as f64; // k - j
                                      // integral over [t_j, t_j + dt) of (t_k - s) ds = dt^2 (age - 1/2)
            let w = self.dt * self.dt * (age - 0.5);
            acc[0] += omega.x * w;
            acc[1] += omega.y * w;
            acc[2] += omega.x * self.dt;
            acc[3] += omega.y * self.dt;
        }
        acc
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Double integrator `zeta' = A zeta + B (u + p)` advanced exactly over one step with u and p
    /// held.
    fn exact_step(z: &Vector4<f64>, u: Vector2<f64>, dt: f64) -> Vector4<f64> {
        Vector4::new(
            z[0] + dt * z[2] + 0.5 * dt * dt * u.x,
            z[1] + dt * z[3] + 0.5 * dt * dt * u.y,
            z[2] + dt * u.x,
            z[3] + dt * u.y,
        )
    }

    fn input(k: usize, dt: f64) -> Vector2<f64> {
        let t = k as f64 * dt;
        Vector2::new(0.3 * (1.1 * t).sin() + 0.1, -0.2 * (0.7 * t).cos())
    }

    /// Runs the setting of eq. (17): the plant receives the input the ground station knows,
    /// itself delayed by N steps, plus a constant unknown perturbation `p`. Returns, per
    /// predictor step k >= 0, the prediction error `|X(t_k) - zeta(t_k + r)|`.
    fn delayed_input_errors(
        kind: PredictorKind,
        p: Vector2<f64>,
        n: usize,
        dt: f64,
        steps: usize,
    ) -> Vec<f64> {
        let zeta0 = Vector4::new(0.2, -0.1, 0.0, 0.0);
        let mut pred = Predictor::new(kind, dt, n, zeta0);
        // states[k] = zeta(t_k); Omega_j = input(j) for j >= 0, zero before.
        let mut states = vec![zeta0];
        for k in 0..steps + n {
            let applied = if k >= n {
                input(k - n, dt)
            } else {
                Vector2::zeros()
            };
            let next = exact_step(&states[k], applied + p, dt);
            states.push(next);
        }
        (0..steps)
            .map(|k| {
                let omega_prev = if k >= 1 {
                    input(k - 1, dt)
                } else {
                    Vector2::zeros()
                };
                let x = pred.update(states[k], omega_prev);
                (x - states[k + n]).norm()
            })
            .collect()
    }

    #[test]
    fn standard_is_exact_for_delayed_input_without_disturbance() {
        let errs = delayed_input_errors(PredictorKind::Standard, Vector2::zeros(), 400, 1e-3, 3000);
        let worst = errs.iter().cloned().fold(0.0, f64::max);
        assert!(worst < 1e-12, "worst error {worst}");
    }

    #[test]
    fn robust_removes_a_constant_disturbance_that_standard_keeps() {
        let (n, dt) = (400, 1e-3);
        let p = Vector2::new(0.05, -0.03);
        let standard = delayed_input_errors(PredictorKind::Standard, p, n, dt, 3000);
        let robust = delayed_input_errors(PredictorKind::Robust, p, n, dt, 3000);
        // The perturbation acts from t = 0, so after 2r both windows hold it entirely.
        let robust_late = robust[2 * n..].iter().cloned().fold(0.0, f64::max);
        let standard_late = standard[2 * n..]
            .iter()
            .cloned()
            .fold(f64::INFINITY, f64::min);
        assert!(robust_late < 1e-12, "robust after 2r: {robust_late}");
        // A constant p over r moves the position by p r^2 / 2 and the velocity by p r.
        let expected = {
            let r = n as f64 * dt;
            let e = Vector4::new(p.x * r * r / 2.0, p.y * r * r / 2.0, p.x * r, p.y * r);
            e.norm()
        };
        assert!(
            (standard_late - expected).abs() < 1e-9,
            "standard keeps {standard_late}, expected {expected}"
        );
        // Before r the window does not yet hold a full r of the perturbation.
        assert!(robust[n / 2] > 1e-6, "robust at r/2: {}", robust[n / 2]);
    }

    #[test]
    fn kinematic_is_exact_for_constant_velocity() {
        let (n, dt) = (250, 1e-3);
        let v = Vector2::new(0.4, -0.25);
        let mut pred = Predictor::new(
            PredictorKind::Kinematic,
            dt,
            n,
            Vector4::new(1.0, 2.0, v.x, v.y),
        );
        for k in 0..2000 {
            let t = k as f64 * dt;
            let z = Vector4::new(1.0 + v.x * t, 2.0 + v.y * t, v.x, v.y);
            let future = t + n as f64 * dt;
            let truth = Vector4::new(1.0 + v.x * future, 2.0 + v.y * future, v.x, v.y);
            let x = pred.update(z, Vector2::new(0.7, -0.3));
            assert!((x - truth).norm() < 1e-12);
        }
    }

    #[test]
    fn sliding_sums_agree_with_direct_quadrature() {
        let (n, dt) = (173, 1e-3);
        let mut pred = Predictor::new(PredictorKind::Standard, dt, n, Vector4::zeros());
        for k in 0..5000 {
            let z = Vector4::new(0.1 * k as f64 * dt, 0.0, 0.3, -0.1);
            let x = pred.update(z, input(k, dt) * 10.0);
            let direct = pred.standard_by_quadrature(&z);
            assert!(
                (x - direct).norm() < 1e-12,
                "step {k}: {}",
                (x - direct).norm()
            );
        }
    }

    #[test]
    fn zero_horizon_predicts_the_present() {
        let z = Vector4::new(1.0, 2.0, 3.0, 4.0);
        for kind in PredictorKind::ALL {
            let mut pred = Predictor::new(kind, 1e-3, 0, Vector4::zeros());
            assert_eq!(pred.update(z, Vector2::new(5.0, 6.0)), z, "{kind}");
        }
    }

    #[test]
    fn names_round_trip() {
        for kind in PredictorKind::ALL {
            assert_eq!(kind.name().parse::<PredictorKind>(), Ok(kind));
        }
        assert!("smith".parse::<PredictorKind>().is_err());
    }
}
