//! Input disturbances `d = [d_F, d_tau]` added to the actuator input (eq. 4), as functions of
//! time: sums of sinusoids (the paper scenario), constants, or nothing.

use crate::bounds;
use crate::input::Input;
use serde::{Deserialize, Serialize};

/// One term `amplitude * sin(rate * t + phase)` (or `cos`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sinusoid {
    /// Amplitude [N or N m], |amplitude| <= 1e6.
    pub amplitude: f64,
    /// Angular rate [rad/s], |rate| <= 1e4.
    pub rate: f64,
    /// Phase [rad] (default 0), |phase| <= 1e4.
    #[serde(default)]
    pub phase: f64,
    /// Use cosine instead of sine (default false).
    #[serde(default)]
    pub cosine: bool,
}

impl Sinusoid {
    fn at(&self, t: f64) -> f64 {
        let arg = self.rate * t + self.phase;
        self.amplitude * if self.cosine { arg.cos() } else { arg.sin() }
    }
}

/// A disturbance profile. In files: `{ kind = "zero" }`, `{ kind = "constant", force, torque }`
/// or `{ kind = "sinusoids", force = [..], torque = [..] }`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Disturbance {
    /// No disturbance.
    #[default]
    Zero,
    /// A constant force [N] and torque [N m].
    Constant {
        /// Force [N], |force| <= 1e6.
        force: f64,
        /// Torque [N m], |torque| <= 1e6.
        torque: f64,
    },
    /// Sums of sinusoids on each channel (at most 64 terms each).
    Sinusoids {
        /// Terms of d_F [N].
        #[serde(default)]
        force: Vec<Sinusoid>,
        /// Terms of d_tau [N m].
        #[serde(default)]
        torque: Vec<Sinusoid>,
    },
}

impl Disturbance {
    /// The value at time `t` [s].
    pub fn at(&self, t: f64) -> Input {
        match self {
            Disturbance::Zero => Input::default(),
            Disturbance::Constant { force, torque } => Input {
                force: *force,
                torque: *torque,
            },
            Disturbance::Sinusoids { force, torque } => Input {
                force: force.iter().map(|s| s.at(t)).sum(),
                torque: torque.iter().map(|s| s.at(t)).sum(),
            },
        }
    }

    /// The paper scenario's disturbance of robot `i` (0 = leader), SCENARIO.md:
    /// `d_F = 0.02 sin(1.5 t + 0.7 i) + 0.01 cos(0.5 t)`,
    /// `d_tau = 2e-5 sin(2 t + 0.7 i) + 1e-5 cos(0.7 t + 0.7 i)`.
    pub fn paper(i: usize) -> Self {
        let ph = 0.7 * i as f64;
        let term = |amplitude, rate, phase, cosine| Sinusoid {
            amplitude,
            rate,
            phase,
            cosine,
        };
        Disturbance::Sinusoids {
            force: vec![term(0.02, 1.5, ph, false), term(0.01, 0.5, 0.0, true)],
            torque: vec![term(2e-5, 2.0, ph, false), term(1e-5, 0.7, ph, true)],
        }
    }

    /// Checks every parameter against its range ([`crate::bounds`]); on error, the field
    /// below the disturbance (`.force`, `.torque[1].rate`, `.force` for too many terms) and
    /// what is allowed.
    pub fn check(&self) -> Result<(), (String, String)> {
        match self {
            Disturbance::Zero => Ok(()),
            Disturbance::Constant { force, torque } => {
                for (name, v) in [("force", force), ("torque", torque)] {
                    bounds::DISTURBANCE
                        .check(*v)
                        .map_err(|m| (format!(".{name}"), m))?;
                }
                Ok(())
            }
            Disturbance::Sinusoids { force, torque } => {
                for (name, terms) in [("force", force), ("torque", torque)] {
                    if terms.len() > bounds::MAX_SINUSOIDS {
                        return Err((
                            format!(".{name}"),
                            format!(
                                "at most {} terms, got {}",
                                bounds::MAX_SINUSOIDS,
                                terms.len()
                            ),
                        ));
                    }
                    for (i, s) in terms.iter().enumerate() {
                        for (part, v, range) in [
                            ("amplitude", s.amplitude, bounds::DISTURBANCE),
                            ("rate", s.rate, bounds::DISTURBANCE_RATE),
                            ("phase", s.phase, bounds::PHASE),
                        ] {
                            range
                                .check(v)
                                .map_err(|m| (format!(".{name}[{i}].{part}"), m))?;
                        }
                    }
                }
                Ok(())
            }
        }
    }

    /// True when every parameter is finite.
    pub fn is_finite(&self) -> bool {
        match self {
            Disturbance::Zero => true,
            Disturbance::Constant { force, torque } => force.is_finite() && torque.is_finite(),
            Disturbance::Sinusoids { force, torque } => force
                .iter()
                .chain(torque)
                .all(|s| s.amplitude.is_finite() && s.rate.is_finite() && s.phase.is_finite()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_profile_matches_scenario_formula() {
        let d = Disturbance::paper(2);
        let t: f64 = 3.3;
        let f = 0.02 * (1.5 * t + 1.4).sin() + 0.01 * (0.5 * t).cos();
        let q = 2e-5 * (2.0 * t + 1.4).sin() + 1e-5 * (0.7 * t + 1.4).cos();
        let v = d.at(t);
        assert!((v.force - f).abs() < 1e-15 && (v.torque - q).abs() < 1e-18);
    }
}
