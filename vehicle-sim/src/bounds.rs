//! The ranges every numeric configuration value must lie in, shared by the vehicle file and
//! the ground station's scenario file (the table in README.md, "Configuration ranges"). They
//! are generous for rover simulations and keep every run finite and its memory bounded.

use serde::{Deserialize, Deserializer};

/// A closed range `[lo, hi]` of a field, with its unit for messages.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    /// Smallest allowed value.
    pub lo: f64,
    /// Largest allowed value.
    pub hi: f64,
    /// Unit shown in messages ("s", "m", "kg", ...; empty for none).
    pub unit: &'static str,
}

impl Range {
    const fn new(lo: f64, hi: f64, unit: &'static str) -> Self {
        Self { lo, hi, unit }
    }

    /// `[-hi, hi]`.
    const fn symmetric(hi: f64, unit: &'static str) -> Self {
        Self::new(-hi, hi, unit)
    }

    /// `v` when it is finite and in range, else what is allowed.
    pub fn check(&self, v: f64) -> Result<f64, String> {
        if v.is_finite() && v >= self.lo && v <= self.hi {
            Ok(v)
        } else {
            let unit = if self.unit.is_empty() {
                String::new()
            } else {
                format!(" {}", self.unit)
            };
            Err(format!(
                "must be a number in [{}, {}]{unit}, got {v}",
                number(self.lo),
                number(self.hi)
            ))
        }
    }
}

/// `v` in plain notation when that is short, else in exponent notation (`1e6`, `1e-9`).
fn number(v: f64) -> String {
    if v == 0.0 || (v.abs() > 1e-3 && v.abs() < 1e4) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// Masses, true and nominal [kg]: from a 1 g toy to a 10 t vehicle, what a rover can be.
pub const MASS: Range = Range::new(1e-3, 1e4, "kg");
/// Moments of inertia, true and nominal [kg m^2].
pub const INERTIA: Range = Range::new(1e-7, 1e4, "kg m^2");
/// Hand distance l [m].
pub const HAND: Range = Range::new(1e-4, 10.0, "m");
/// Controller gains lambda [1/s], k1 and k2.
///
/// Real rovers' gains are within [1e-3, 1e4]; some of those still make the loop diverge
/// (k1 = 1e4 does at the paper's 1 ms step), which the vehicle's runaway failsafe catches
/// (`crate::runtime::RUNAWAY_SPEED`).
pub const GAIN: Range = Range::new(1e-3, 1e4, "");
/// The stock-rover law's follow gain FOLL_POS_P [1/s] (0: velocity only).
pub const FOLLOW_GAIN: Range = Range::new(0.0, 100.0, "1/s");
/// Default of the follow gain: ArduPilot's `AP_FOLLOW_POS_P_DEFAULT`.
pub const DEFAULT_FOLLOW_GAIN: f64 = 0.1;
/// Positions and offsets, each coordinate [m].
pub const POSITION: Range = Range::symmetric(1e4, "m");
/// Initial linear speed [m/s].
pub const SPEED: Range = Range::symmetric(1e3, "m/s");
/// Initial angular speed [rad/s].
pub const TURN_RATE: Range = Range::symmetric(1e3, "rad/s");
/// Initial heading [rad].
pub const HEADING: Range = Range::symmetric(1e3, "rad");
/// Disturbance force amplitudes and constants [N], torques [N m].
pub const DISTURBANCE: Range = Range::symmetric(1e6, "");
/// Disturbance angular rates [rad/s].
pub const DISTURBANCE_RATE: Range = Range::symmetric(1e4, "rad/s");
/// Disturbance phases [rad].
pub const PHASE: Range = Range::symmetric(1e4, "rad");
/// Failsafe times: coasting after, holding after [s] (the parameters FS_COAST, FS_HOLD).
pub const FAILSAFE_TIME: Range = Range::new(1e-3, 1e3, "s");
/// Telemetry rate [Hz] (the parameter TELEM_RATE): at most 100 Hz
/// ([`crate::streams::MIN_INTERVAL_US`]), twice the default.
pub const TELEMETRY_RATE: Range = Range::new(0.1, 100.0, "Hz");
/// Terms per channel of a sinusoid disturbance.
pub const MAX_SINUSOIDS: usize = 64;
/// The paper disturbance's robot index (SCENARIO.md defines robots 0, 1 and 2).
pub const PAPER_INDEX_MAX: usize = 2;

/// The ranges of an initial state `[x, y, v, w, th]`, with each component's name.
pub const INITIAL: [Range; 5] = [POSITION, POSITION, SPEED, TURN_RATE, HEADING];

/// Deserializes a fixed-length array of numbers, refusing any other length (the TOML reader
/// would otherwise drop extra elements silently).
pub fn exact<'de, D: Deserializer<'de>, const N: usize>(d: D) -> Result<[f64; N], D::Error> {
    use serde::de::Error;
    let v = Vec::<f64>::deserialize(d)?;
    let n = v.len();
    v.try_into()
        .map_err(|_| D::Error::custom(format!("expected an array of exactly {N} numbers, got {n}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_refuse_non_finite_and_out_of_range() {
        assert_eq!(MASS.check(0.2), Ok(0.2));
        for v in [f64::NAN, f64::INFINITY, 0.0, 1e308, -1.0] {
            let e = MASS.check(v).unwrap_err();
            assert!(e.contains("[1e-3, 1e4] kg"), "{e}");
        }
        assert!(POSITION.check(-1e4).is_ok() && POSITION.check(1.0001e4).is_err());
    }

    #[test]
    fn arrays_of_the_wrong_length_are_refused() {
        #[derive(Debug, Deserialize)]
        struct T {
            #[serde(deserialize_with = "exact")]
            #[allow(dead_code)]
            a: [f64; 2],
        }
        assert!(toml::from_str::<T>("a = [1.0, 2.0]").is_ok());
        for bad in ["a = [1.0, 2.0, 3.0]", "a = [1.0]"] {
            let e = toml::from_str::<T>(bad).unwrap_err().to_string();
            assert!(e.contains("exactly 2 numbers"), "{e}");
        }
    }
}
