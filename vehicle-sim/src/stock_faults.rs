//! The faults a stock profile can be told to show: a command it refuses (`FaultOn`), a mode
//! change by someone else (`Takeover`), and a boot that is not ready at once (`StockBoot`).

use proto::autopilot::Autopilot;
use std::str::FromStr;

/// What a fault flag acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultOn {
    /// COMPONENT_ARM_DISARM.
    Arm,
    /// DO_SET_MODE (and SET_MODE).
    Mode,
}

impl FromStr for FaultOn {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "arm" => Ok(FaultOn::Arm),
            "mode" => Ok(FaultOn::Mode),
            _ => Err(format!("unknown fault target `{s}` (allowed: arm, mode)")),
        }
    }
}

/// A pilot taking over at `at` (vehicle clock, s) and handing back at `back`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Takeover {
    /// When the pilot switches to MANUAL [s].
    pub at: f64,
    /// When the pilot switches back to GUIDED / OFFBOARD [s], if ever.
    pub back: Option<f64>,
}

impl FromStr for Takeover {
    type Err = String;
    /// `AT` or `AT:BACK`, seconds, finite, >= 0, BACK after AT.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let num = |v: &str| -> Result<f64, String> {
            match v.trim().parse::<f64>() {
                Ok(x) if x.is_finite() && x >= 0.0 => Ok(x),
                _ => Err(format!(
                    "`{s}`: expected AT[:BACK], seconds, finite and >= 0"
                )),
            }
        };
        let (at, back) = match s.split_once(':') {
            Some((a, b)) => (num(a)?, Some(num(b)?)),
            None => (num(s)?, None),
        };
        if back.is_some_and(|b| b <= at) {
            return Err(format!("`{s}`: BACK must come after AT"));
        }
        Ok(Takeover { at, back })
    }
}

/// The fault flags.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Faults {
    /// Commands answered DENIED.
    pub refuse: Vec<FaultOn>,
    /// Commands answered ACCEPTED that change nothing.
    pub ack_only: Vec<FaultOn>,
    /// A pilot's takeover.
    pub takeover: Option<Takeover>,
}

/// How a stock firmware comes up after a cold boot, on its own clock [s] from its boot (its
/// first heartbeat). ArduPilot Rover's SITL (`rover-skid`, these machines, docs/rovers.md):
/// INITIALISING for 1.4 s, then its `INITIAL_MODE` (MANUAL); GLOBAL_POSITION_INT at latitude and
/// longitude 0 until its GPS has a fix at 8.9 s; SYS_STATUS's pre-arm bit healthy from 23.2 s;
/// arming refused (`MAV_RESULT_FAILED` with the reason in a STATUSTEXT) until its EKF3 is the
/// active AHRS at 41.1 s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StockBoot {
    /// The heartbeat says INITIALISING until then, then the initial mode (ArduPilot).
    pub initialised: f64,
    /// No position (latitude and longitude 0) until then.
    pub fix: f64,
    /// SYS_STATUS's pre-arm bit healthy from then.
    pub prearm_healthy: f64,
    /// Arming is refused until then.
    pub armable: f64,
}

impl StockBoot {
    /// ArduPilot Rover's SITL, measured.
    pub const ARDUPILOT: StockBoot = StockBoot {
        initialised: 1.4,
        fix: 8.9,
        prearm_healthy: 23.2,
        armable: 41.1,
    };

    /// Ready at once (the profile as before: tests that do not wait for a boot).
    pub const AT_ONCE: StockBoot = StockBoot {
        initialised: 0.0,
        fix: 0.0,
        prearm_healthy: 0.0,
        armable: 0.0,
    };

    /// The measured boot of `autopilot`'s firmware with arming possible from `armable` [s]
    /// instead, the earlier stages no later than that.
    pub fn armable_after(autopilot: Autopilot, armable: Option<f64>) -> StockBoot {
        let base = match autopilot {
            Autopilot::ArdupilotRover => Self::ARDUPILOT,
            _ => Self::AT_ONCE,
        };
        match armable {
            None => base,
            Some(a) => {
                let a = if a.is_finite() { a.max(0.0) } else { 0.0 };
                StockBoot {
                    initialised: base.initialised.min(a),
                    fix: base.fix.min(a),
                    prearm_healthy: base.prearm_healthy.min(a),
                    armable: a,
                }
            }
        }
    }
}
