//! The chattering measure: how much a follower's actuator input `u = (F, tau)` moves. Per
//! follower and input component, over the samples with `t >= metrics.from`:
//!
//! - the total variation per second, `sum_k |u_k - u_{k-1}| / (t_last - t_first)`, [N/s] for
//!   the force and [N m/s] for the torque: an input that flips by `A` every step of `dt`
//!   scores `A / dt`, a smooth one the mean of `|du/dt|`;
//! - the RMS of the step-to-step change `u_k - u_{k-1}` [N, N m].
//!
//! The simulation world samples every control step (1 ms in the paper scenario); the ground
//! station samples what the telemetry reports (50 Hz), so its numbers see only the part of
//! the chattering that survives that sampling.

use vehicle_sim::Input;

/// One follower's input variation so far.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct InputVariation {
    first: Option<f64>,
    last: Option<(f64, Input)>,
    tv: [f64; 2],
    sum_sq: [f64; 2],
    steps: u64,
}

/// The reduced numbers of one follower's input.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct InputSummary {
    /// Total variation of the force per second [N/s].
    pub force_tv_per_s: f64,
    /// Total variation of the torque per second [N m/s].
    pub torque_tv_per_s: f64,
    /// RMS of the force's step-to-step change [N].
    pub force_step_rms: f64,
    /// RMS of the torque's step-to-step change [N m].
    pub torque_step_rms: f64,
}

impl InputVariation {
    /// The input `u` at `t` (samples in time order).
    pub fn add(&mut self, t: f64, u: Input) {
        if let Some((_, prev)) = self.last {
            let d = [u.force - prev.force, u.torque - prev.torque];
            for (c, d) in d.iter().enumerate() {
                self.tv[c] += d.abs();
                self.sum_sq[c] += d * d;
            }
            self.steps += 1;
        }
        self.first.get_or_insert(t);
        self.last = Some((t, u));
    }

    /// The reduced numbers; NaN when fewer than two samples came (no change measured).
    pub fn summary(&self) -> InputSummary {
        let span = match (self.first, self.last) {
            (Some(a), Some((b, _))) if b > a => b - a,
            _ => f64::NAN,
        };
        let rms = |c: usize| {
            if self.steps == 0 {
                f64::NAN
            } else {
                (self.sum_sq[c] / self.steps as f64).sqrt()
            }
        };
        InputSummary {
            force_tv_per_s: self.tv[0] / span,
            torque_tv_per_s: self.tv[1] / span,
            force_step_rms: rms(0),
            torque_step_rms: rms(1),
        }
    }
}

/// The worst (largest) of each number over `followers`; NaN without followers.
pub fn worst(followers: &[InputSummary]) -> InputSummary {
    let max = |f: fn(&InputSummary) -> f64| {
        followers
            .iter()
            .map(f)
            .fold(f64::NAN, |a, b| if a.is_nan() || b > a { b } else { a })
    };
    InputSummary {
        force_tv_per_s: max(|s| s.force_tv_per_s),
        torque_tv_per_s: max(|s| s.torque_tv_per_s),
        force_step_rms: max(|s| s.force_step_rms),
        torque_step_rms: max(|s| s.torque_step_rms),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn u(force: f64, torque: f64) -> Input {
        Input { force, torque }
    }

    #[test]
    fn a_flipping_input_scores_its_amplitude_per_step() {
        let mut v = InputVariation::default();
        for k in 0..=1000 {
            let s = if k % 2 == 0 { 1.0 } else { -1.0 };
            v.add(k as f64 * 1e-3, u(0.2 * s, 0.0));
        }
        let s = v.summary();
        assert!((s.force_tv_per_s - 400.0).abs() < 1e-9, "{s:?}");
        assert!((s.force_step_rms - 0.4).abs() < 1e-12);
        assert_eq!(s.torque_tv_per_s, 0.0);
    }

    #[test]
    fn a_ramp_scores_its_slope() {
        let mut v = InputVariation::default();
        for k in 0..=100 {
            let t = k as f64 * 0.01;
            v.add(t, u(0.0, -3.0 * t));
        }
        assert!((v.summary().torque_tv_per_s - 3.0).abs() < 1e-9);
        assert!(InputVariation::default().summary().force_tv_per_s.is_nan());
    }
}
