//! The vehicle file: one robot's true parameters, controller, disturbance and initial state,
//! and optionally its geodetic home, as the `vehicle-sim` process reads it (`--vehicle FILE`). `gcs up` writes one per robot
//! from the scenario; without a file a vehicle is the paper scenario's robot for its system id.

use crate::bounds;
use crate::controller::{ControllerKind, NominalParams, StaGains};
use crate::disturbance::Disturbance;
use crate::plant::{PlantParams, State};
use crate::vehicle::VehicleConfig;
use proto::rover::Home;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Why a TOML file was refused: a vehicle file here, a scenario file in the ground station
/// (`station::config::ConfigError` is this type). Every message starts with the file's path.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// The file could not be read.
    /// (The I/O error is the source, printed after this by `{:#}`, not a second time here.)
    #[error("{path}: cannot read")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not valid TOML or does not match the schema (unknown key, wrong type).
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message, which names the key and the line.
        message: String,
    },
    /// A field holds a value outside what is allowed.
    #[error("{path}: field `{field}`: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Dotted path of the field, e.g. `gains.k2[1]` or `followers[1].formation[0].at`.
        field: String,
        /// What is wrong and what would be valid.
        message: String,
    },
}

/// One robot as written in a vehicle file. Units SI.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleFile {
    /// True plant parameters.
    pub plant: PlantParams,
    /// What the controller assumes (`hand` must equal the plant's: l is known exactly).
    pub nominal: NominalParams,
    /// Sliding gain lambda per axis [1/s], each in [1e-3, 1e4].
    #[serde(deserialize_with = "crate::bounds::exact")]
    pub lambda: [f64; 2],
    /// Super-twisting gains.
    pub gains: StaGains,
    /// Discretization of the super-twisting law: `sta` (explicit Euler, the paper's; default)
    /// or `implicit-sta` (implicit Euler, chattering-free). `vehicle-sim --controller`
    /// overrides it.
    #[serde(default, skip_serializing_if = "is_default")]
    pub controller: ControllerKind,
    /// The `stock-rover` law's follow gain `FOLL_POS_P` [1/s], in [0, 100] (default 0.1,
    /// ArduPilot's).
    #[serde(
        default = "default_follow_gain",
        skip_serializing_if = "is_default_follow_gain"
    )]
    pub foll_pos_p: f64,
    /// Input disturbance.
    pub disturbance: Disturbance,
    /// Initial state [x, y, v, w, th]: |x|, |y| <= 1e4 m, |v| <= 1e3 m/s, |w| <= 1e3 rad/s,
    /// |th| <= 1e3 rad.
    #[serde(deserialize_with = "crate::bounds::exact")]
    pub initial: [f64; 5],
    /// Geodetic home of the local frame: `[lat, lon]` or `[lat, lon, alt]`, degrees (WGS84)
    /// and metres above mean sea level; latitude in [-90, 90], longitude in [-180, 180],
    /// altitude in [-1000, 10000] (default 584). Absent: ArduPilot SITL's home
    /// (-35.363261, 149.165230, 584). `vehicle-sim --home` overrides it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub home: Option<Vec<f64>>,
    /// Which autopilot the vehicle behaves as: `formation` (ours, the default),
    /// `ardupilot-rover` or `px4` (the stock profiles, `vehicle_sim::stock`).
    /// `vehicle-sim --autopilot` overrides it.
    #[serde(default, skip_serializing_if = "is_default")]
    pub autopilot: proto::autopilot::Autopilot,
}

/// Left out of the file at its default (`sta`, `formation`).
fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}

fn default_follow_gain() -> f64 {
    bounds::DEFAULT_FOLLOW_GAIN
}

fn is_default_follow_gain(v: &f64) -> bool {
    *v == bounds::DEFAULT_FOLLOW_GAIN
}

impl From<&VehicleConfig> for VehicleFile {
    fn from(c: &VehicleConfig) -> Self {
        Self {
            plant: c.plant,
            nominal: c.nominal,
            lambda: c.lambda,
            gains: c.gains,
            controller: c.controller,
            foll_pos_p: c.follow_gain,
            disturbance: c.disturbance.clone(),
            initial: c.initial.to_array(),
            home: None,
            autopilot: proto::autopilot::Autopilot::Formation,
        }
    }
}

impl VehicleFile {
    /// TOML text of this file.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("vehicle file serializes")
    }

    /// Reads and checks a vehicle file.
    pub fn load(path: &Path) -> Result<VehicleConfig, FileError> {
        Self::read(path)?.check(path)
    }

    /// Reads a vehicle file as written, unchecked ([`VehicleFile::check`],
    /// [`VehicleFile::home`] check it).
    pub fn read(path: &Path) -> Result<VehicleFile, FileError> {
        let text = std::fs::read_to_string(path).map_err(|source| FileError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        toml::from_str(&text).map_err(|e| FileError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
    }

    /// The file's `home`, checked; None when it has none.
    pub fn home(&self, path: &Path) -> Result<Option<Home>, FileError> {
        self.home
            .as_deref()
            .map(|v| {
                Home::from_slice(v).map_err(|e| FileError::Invalid {
                    path: path.to_path_buf(),
                    field: "home".to_string(),
                    message: format!("{e}; write [lat, lon] or [lat, lon, alt]"),
                })
            })
            .transpose()
    }

    /// Checks every value and builds the [`VehicleConfig`].
    pub fn check(&self, path: &Path) -> Result<VehicleConfig, FileError> {
        let invalid = |field: &str, message: String| FileError::Invalid {
            path: path.to_path_buf(),
            field: field.to_string(),
            message,
        };
        let ranged = [
            ("plant.mass", self.plant.mass, bounds::MASS),
            ("plant.inertia", self.plant.inertia, bounds::INERTIA),
            ("plant.hand", self.plant.hand, bounds::HAND),
            ("nominal.mass", self.nominal.mass, bounds::MASS),
            ("nominal.inertia", self.nominal.inertia, bounds::INERTIA),
            ("nominal.hand", self.nominal.hand, bounds::HAND),
            ("lambda[0]", self.lambda[0], bounds::GAIN),
            ("lambda[1]", self.lambda[1], bounds::GAIN),
            ("gains.k1[0]", self.gains.k1[0], bounds::GAIN),
            ("gains.k1[1]", self.gains.k1[1], bounds::GAIN),
            ("gains.k2[0]", self.gains.k2[0], bounds::GAIN),
            ("gains.k2[1]", self.gains.k2[1], bounds::GAIN),
            ("foll_pos_p", self.foll_pos_p, bounds::FOLLOW_GAIN),
        ];
        for (field, v, range) in ranged {
            range.check(v).map_err(|m| invalid(field, m))?;
        }
        for (i, (v, range)) in self.initial.iter().zip(bounds::INITIAL).enumerate() {
            range
                .check(*v)
                .map_err(|m| invalid(&format!("initial[{i}]"), m))?;
        }
        self.disturbance
            .check()
            .map_err(|(field, m)| invalid(&format!("disturbance{field}"), m))?;
        Ok(VehicleConfig {
            plant: self.plant,
            nominal: self.nominal,
            lambda: self.lambda,
            gains: self.gains,
            controller: self.controller,
            follow_gain: self.foll_pos_p,
            disturbance: self.disturbance.clone(),
            initial: State::from_array(self.initial),
        })
    }
}

/// The paper scenario's robot `index` (0 = leader, 1 and 2 the followers; SCENARIO.md), for a
/// vehicle started without a file. `configs/paper.toml` says the same (checked by a test in
/// the ground station).
pub fn paper_robot(index: usize) -> Option<VehicleConfig> {
    let initial = match index {
        0 => [0.0, 0.0, 0.0, 0.0, 0.0],
        1 => [-1.0, 1.0, 0.0, 0.0, 0.3],
        2 => [-1.0, -1.0, 0.0, 0.0, -0.3],
        _ => return None,
    };
    Some(VehicleConfig {
        plant: PlantParams::default(),
        nominal: NominalParams::default(),
        lambda: [1.0, 1.0],
        gains: StaGains::default(),
        controller: ControllerKind::Sta,
        follow_gain: bounds::DEFAULT_FOLLOW_GAIN,
        disturbance: Disturbance::paper(index),
        initial: State::from_array(initial),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_round_trips_through_toml() {
        let cfg = paper_robot(2).unwrap();
        let text = VehicleFile::from(&cfg).to_toml();
        let back: VehicleFile = toml::from_str(&text).unwrap();
        assert_eq!(back.check(Path::new("x.toml")).unwrap(), cfg);
        // `sta`, the default, is not written; another controller is, and reads back.
        assert!(!text.contains("controller"), "{text}");
        let mut implicit = cfg.clone();
        implicit.controller = ControllerKind::ImplicitSta;
        let text = VehicleFile::from(&implicit).to_toml();
        assert!(text.contains("controller = \"implicit-sta\""), "{text}");
        let back: VehicleFile = toml::from_str(&text).unwrap();
        assert_eq!(back.check(Path::new("x.toml")).unwrap(), implicit);
        let bad = text.replace("\"implicit-sta\"", "\"twisting\"");
        let e = toml::from_str::<VehicleFile>(&bad).unwrap_err().to_string();
        assert!(e.contains("twisting") && e.contains("implicit-sta"), "{e}");
    }

    #[test]
    fn bad_values_name_the_field() {
        let mut f = VehicleFile::from(&paper_robot(1).unwrap());
        f.gains.k2[1] = 0.0;
        let e = f.check(Path::new("v.toml")).unwrap_err().to_string();
        assert!(e.contains("v.toml") && e.contains("gains.k2[1]"), "{e}");
        let text = VehicleFile::from(&paper_robot(1).unwrap())
            .to_toml()
            .replace("[plant]", "[plant]\nmas = 1.0");
        let e = toml::from_str::<VehicleFile>(&text)
            .unwrap_err()
            .to_string();
        assert!(e.contains("mas"), "{e}");
    }

    #[test]
    fn huge_values_and_wrong_lengths_are_refused() {
        let good = VehicleFile::from(&paper_robot(1).unwrap());
        let mut f = good.clone();
        f.gains.k1[0] = 1e308;
        let e = f.check(Path::new("v.toml")).unwrap_err().to_string();
        assert!(
            e.contains("gains.k1[0]") && e.contains("[1e-3, 1e4]"),
            "{e}"
        );
        let mut f = good.clone();
        f.initial[1] = 1e308;
        let e = f.check(Path::new("v.toml")).unwrap_err().to_string();
        assert!(e.contains("initial[1]"), "{e}");
        let mut f = good.clone();
        f.disturbance = Disturbance::Constant {
            force: 1e300,
            torque: 0.0,
        };
        let e = f.check(Path::new("v.toml")).unwrap_err().to_string();
        assert!(e.contains("disturbance.force"), "{e}");
        let text = good.to_toml().replace(
            "initial = [-1.0, 1.0, 0.0, 0.0, 0.3]",
            "initial = [-1.0, 1.0, 0.0, 0.0, 0.3, 7.0]",
        );
        assert_ne!(text, good.to_toml(), "fixture");
        let e = toml::from_str::<VehicleFile>(&text)
            .unwrap_err()
            .to_string();
        assert!(e.contains("exactly 5 numbers"), "{e}");
    }

    #[test]
    fn home_is_optional_and_checked() {
        let good = VehicleFile::from(&paper_robot(1).unwrap());
        let p = Path::new("v.toml");
        assert_eq!(good.home(p).unwrap(), None);
        assert!(!good.to_toml().contains("home"), "absent stays absent");
        let with = |text: &str| {
            let toml = format!("home = {text}\n{}", good.to_toml());
            toml::from_str::<VehicleFile>(&toml).unwrap()
        };
        assert_eq!(
            with("[47.397742, 8.545594, 488.0]").home(p).unwrap(),
            Some(Home::new(47.397742, 8.545594, 488.0).unwrap())
        );
        let two = with("[47.5, 8.5]").home(p).unwrap().unwrap();
        assert_eq!(
            (two.lat(), two.lon(), two.alt()),
            (47.5, 8.5, Home::SITL.alt())
        );
        // It survives the round trip, and the plant is untouched by it.
        let f = with("[1.0, 2.0]");
        let back: VehicleFile = toml::from_str(&f.to_toml()).unwrap();
        assert_eq!(back.home, Some(vec![1.0, 2.0]));
        assert_eq!(f.check(p).unwrap(), paper_robot(1).unwrap());
        for (bad, says) in [
            ("[91.0, 0.0]", "latitude 91"),
            ("[0.0, -181.0]", "longitude -181"),
            ("[0.0, 0.0, 20000.0]", "altitude 20000"),
            ("[1.0]", "[lat, lon]"),
            ("[1.0, 2.0, 3.0, 4.0]", "[lat, lon]"),
        ] {
            let e = with(bad).home(p).unwrap_err().to_string();
            assert!(
                e.contains("v.toml") && e.contains("field `home`") && e.contains(says),
                "{bad}: {e}"
            );
        }
    }

    #[test]
    fn unreadable_file_states_the_os_error_once() {
        let e = VehicleFile::load(Path::new("/nonexistent/v.toml")).unwrap_err();
        let all = format!("{:#}", anyhow::Error::from(e));
        assert_eq!(all.matches("os error 2").count(), 1, "{all}");
        assert!(all.contains("/nonexistent/v.toml"), "{all}");
    }
}
